// The sparse Cholesky back ends, above all the complex-structured one: it must solve exactly
// what the real back ends solve, factorising the half-size complex matrix only when the real
// matrix is the real form of a complex Hermitian one.
#include <gtest/gtest.h>

#include <Eigen/Dense>
#include <random>
#include <string>

#include "../../native/src/deform_internal.h"
#include "moebius/generate.h"
#include "moebius/mesh.h"
#include "moebius/solver.h"

namespace moebius {
namespace {

using ComplexSparse = Eigen::SparseMatrix<Complex, Eigen::ColMajor, int>;

// A sparse Hermitian positive definite n x n matrix: a ring with random complex couplings and
// chords, made diagonally dominant.
ComplexSparse hermitianMatrix(Index n, unsigned seed) {
  std::mt19937 random(seed);
  std::uniform_real_distribution<double> uniform(-1.0, 1.0);
  std::vector<Eigen::Triplet<Complex, int>> entries;
  Eigen::VectorXd rowSum = Eigen::VectorXd::Zero(n);
  auto couple = [&](Index i, Index j) {
    if (i == j) return;
    const Complex a(uniform(random), uniform(random));
    entries.emplace_back(static_cast<int>(i), static_cast<int>(j), a);
    entries.emplace_back(static_cast<int>(j), static_cast<int>(i), std::conj(a));
    rowSum[i] += std::abs(a);
    rowSum[j] += std::abs(a);
  };
  for (Index i = 0; i < n; ++i) {
    couple(i, (i + 1) % n);
    couple(i, (i * 7 + 3) % n);
  }
  for (Index i = 0; i < n; ++i) {
    entries.emplace_back(static_cast<int>(i), static_cast<int>(i),
                         Complex(rowSum[i] + 0.5 + 0.5 * uniform(random), 0.0));
  }
  ComplexSparse a(n, n);
  a.setFromTriplets(entries.begin(), entries.end());
  return a;
}

// Lower triangle of the real form: entry a becomes the block [Re a, -Im a; Im a, Re a].
SparseMatrix realFormLower(const ComplexSparse& a) {
  std::vector<Eigen::Triplet<double, int>> entries;
  for (int col = 0; col < a.outerSize(); ++col) {
    for (ComplexSparse::InnerIterator it(a, col); it; ++it) {
      const int I = it.row(), J = col;
      const double re = it.value().real(), im = it.value().imag();
      const int rows[2] = {2 * I, 2 * I + 1}, cols[2] = {2 * J, 2 * J + 1};
      const double block[2][2] = {{re, -im}, {im, re}};
      for (int r = 0; r < 2; ++r) {
        for (int c = 0; c < 2; ++c) {
          if (rows[r] >= cols[c]) entries.emplace_back(rows[r], cols[c], block[r][c]);
        }
      }
    }
  }
  SparseMatrix lower(2 * a.rows(), 2 * a.cols());
  lower.setFromTriplets(entries.begin(), entries.end());
  return lower;
}

Vector randomVector(Index n, unsigned seed) {
  std::mt19937 random(seed);
  std::uniform_real_distribution<double> uniform(-1.0, 1.0);
  Vector v(n);
  for (Index i = 0; i < n; ++i) v[i] = uniform(random);
  return v;
}

// The full symmetric matrix times x, from its lower triangle.
Vector multiplyLower(const SparseMatrix& lower, const Vector& x) {
  return lower.selfadjointView<Eigen::Lower>() * x;
}

bool isComplexMode(const SparseCholesky& factor) {
  return std::string(factor.name()).find("complex") != std::string::npos;
}

TEST(SparseCholeskyTest, ComplexStructuredSolvesTheRealFormOfAHermitianMatrix) {
  for (Index n : {1, 2, 7, 60, 400}) {
    const SparseMatrix lower = realFormLower(hermitianMatrix(n, 11 + static_cast<unsigned>(n)));
    const Vector rhs = randomVector(2 * n, 5);
    auto complex = makeComplexStructuredCholesky();
    complex->analyzePattern(lower);
    ASSERT_TRUE(complex->factorize(lower)) << n;
    EXPECT_TRUE(isComplexMode(*complex)) << n;
    const Vector x = complex->solve(rhs);
    EXPECT_LT((multiplyLower(lower, x) - rhs).lpNorm<Eigen::Infinity>(), 1e-12) << n;
    auto real = makeEigenCholesky();
    real->analyzePattern(lower);
    ASSERT_TRUE(real->factorize(lower));
    EXPECT_LT((x - real->solve(rhs)).lpNorm<Eigen::Infinity>(), 1e-12) << n;
  }
}

TEST(SparseCholeskyTest, AMatrixWithoutTheStructureIsFactorisedAsItIs) {
  const ComplexSparse a = hermitianMatrix(50, 3);
  const Vector rhs = randomVector(100, 8);
  // One diagonal real entry changed: still symmetric positive definite, no longer a real form.
  SparseMatrix broken = realFormLower(a);
  broken.coeffRef(41, 41) += 0.25;
  // An odd size cannot be one either.
  const SparseMatrix odd = broken.topLeftCorner(99, 99);
  for (const SparseMatrix& lower : {broken, odd}) {
    auto factor = makeComplexStructuredCholesky();
    factor->analyzePattern(lower);
    ASSERT_TRUE(factor->factorize(lower));
    EXPECT_FALSE(isComplexMode(*factor));
    const Vector b = rhs.head(lower.rows());
    EXPECT_LT((multiplyLower(lower, factor->solve(b)) - b).lpNorm<Eigen::Infinity>(), 1e-12);
  }
}

TEST(SparseCholeskyTest, LosingTheStructureLaterSwitchesToTheRealFactorisation) {
  const SparseMatrix structured = realFormLower(hermitianMatrix(80, 4));
  SparseMatrix broken = structured;
  broken.coeffRef(17, 16) += 0.1;  // (2I+1, 2J) of a diagonal block: no longer zero
  const Vector rhs = randomVector(160, 9);
  auto factor = makeComplexStructuredCholesky();
  factor->analyzePattern(structured);
  ASSERT_TRUE(factor->factorize(structured));
  EXPECT_TRUE(isComplexMode(*factor));
  ASSERT_TRUE(factor->factorize(broken));
  EXPECT_FALSE(isComplexMode(*factor));
  EXPECT_LT((multiplyLower(broken, factor->solve(rhs)) - rhs).lpNorm<Eigen::Infinity>(), 1e-12);
  // And it stays correct for structured values again.
  ASSERT_TRUE(factor->factorize(structured));
  EXPECT_LT((multiplyLower(structured, factor->solve(rhs)) - rhs).lpNorm<Eigen::Infinity>(), 1e-12);
}

TEST(SparseCholeskyTest, AnIndefiniteComplexMatrixIsReported) {
  ComplexSparse a = hermitianMatrix(30, 6);
  a.coeffRef(12, 12) = Complex(-50.0, 0.0);
  const SparseMatrix lower = realFormLower(a);
  auto factor = makeComplexStructuredCholesky();
  factor->analyzePattern(lower);
  EXPECT_FALSE(factor->factorize(lower));
}

// Records whether the wrapped back end factorised in complex form.
class SpyCholesky final : public SparseCholesky {
 public:
  SpyCholesky(std::unique_ptr<SparseCholesky> inner, int* complexCount, int* realCount)
      : inner_(std::move(inner)), complexCount_(complexCount), realCount_(realCount) {}
  void analyzePattern(const SparseMatrix& lower) override { inner_->analyzePattern(lower); }
  bool factorize(const SparseMatrix& lower) override {
    const bool ok = inner_->factorize(lower);
    ++*(isComplexMode(*inner_) ? complexCount_ : realCount_);
    return ok;
  }
  Vector solve(const Vector& rhs) const override { return inner_->solve(rhs); }
  const char* name() const override { return inner_->name(); }

 private:
  std::unique_ptr<SparseCholesky> inner_;
  int* complexCount_;
  int* realCount_;
};

detail::VertexRoles pinnedRoles(Index numVertices, const std::vector<Index>& pinned) {
  detail::VertexRoles roles;
  roles.pinned.assign(numVertices, 0);
  roles.frozen.assign(numVertices, 0);
  for (Index v : pinned) roles.pinned[v] = 1;
  return roles;
}

// Planar AMAP residuals are holomorphic in (Y, w): its normal matrix is a real form, and the
// complex factorisation gives the real one's iterates. The exact stages' |e|^2 = 1 and
// Im e = 0 are not holomorphic: they take the real path.
TEST(SparseCholeskyTest, PlanarAmapFactorisesInComplexFormWithTheSameIterates) {
  const GeneratedMesh generated = disc(6);
  const PolygonMesh mesh(generated.positions, generated.faces);
  const Index V = mesh.numVertices();
  std::vector<Complex> z(V);
  for (Index v = 0; v < V; ++v) z[v] = {generated.positions(v, 0), generated.positions(v, 1)};
  const detail::VertexRoles roles = pinnedRoles(V, {0, V / 3, V - 1});
  for (DeformMode mode :
       {DeformMode::Amap, DeformMode::MetricConformal, DeformMode::IntersectionAngle}) {
    const LeastSquaresProblem problem = detail::makePlanarProblem(mesh, z, roles, mode, 0.1);
    // Y = 1, w = z with the pins pulled (node order Y, w, then e = 1 for the exact modes).
    Vector start = Vector::Zero(problem.layout.numVariables());
    for (Index n = 0; n < problem.layout.numNodes(); ++n) start[problem.layout.offset(n)] = 1.0;
    for (Index v = 0; v < V; ++v) {
      const Index w = problem.layout.offset(V + v);
      start[w] = z[v].real() * (roles.pinned[v] ? 1.4 : 1.0);
      start[w + 1] = z[v].imag() + (roles.pinned[v] ? 0.2 : 0.0);
    }
    int complexCount = 0, realCount = 0;
    Vector viaComplex = start, viaReal = start;
    ConstrainedGaussNewton complexSolver(
        problem, {},
        std::make_unique<SpyCholesky>(makeComplexStructuredCholesky(), &complexCount, &realCount));
    ConstrainedGaussNewton realSolver(problem, {}, makeEigenCholesky());
    const SolveReport a = complexSolver.solve(viaComplex);
    const SolveReport b = realSolver.solve(viaReal);
    ASSERT_TRUE(a.converged);
    ASSERT_TRUE(b.converged);
    EXPECT_EQ(a.iterations, b.iterations);
    EXPECT_LT((viaComplex - viaReal).lpNorm<Eigen::Infinity>(), 1e-9);
    if (mode == DeformMode::Amap) {
      EXPECT_GT(complexCount, 0);
      EXPECT_EQ(realCount, 0);
    } else {
      EXPECT_EQ(complexCount, 0);
      EXPECT_GT(realCount, 0);
    }
  }
}

}  // namespace
}  // namespace moebius
