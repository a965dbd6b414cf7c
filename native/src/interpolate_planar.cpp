// Planar interpolation (paper 7.1-7.3 in the complex plane).
#include <algorithm>
#include <cmath>
#include <deque>

#include "interpolate_internal.h"
#include "mobius_maps.h"
#include "moebius/algebra.h"

namespace moebius::detail {
namespace {

// Face f owns the node [Re c, Im c, Re d, Im d] of its Möbius denominator c z + d.
inline Complex denominator(const Vector& x, Index f, Complex z) {
  return Complex(x[4 * f], x[4 * f + 1]) * z + Complex(x[4 * f + 2], x[4 * f + 3]);
}

// Writes m (z dc + dd), the derivative of m D(z) in [c; d], as a 2x4 block at (row, column).
inline void putDenominatorJacobian(double* jacobian, int K, int row, int column, Complex m,
                                   Complex z) {
  const Eigen::Matrix2d dc = complexMatrix(m * z), dd = complexMatrix(m);
  for (int r = 0; r < 2; ++r) {
    for (int c = 0; c < 2; ++c) {
      jacobian[(row + r) * K + column + c] = dc(r, c);
      jacobian[(row + r) * K + column + 2 + c] = dd(r, c);
    }
  }
}

// Gradient of |D(z)|^2 in [c; d], times `factor`, into a row at `column`.
inline void putModulusGradient(double* row, int column, Complex D, Complex z, double factor) {
  const Complex I(0.0, 1.0);
  const Complex conjD = std::conj(D);
  row[column + 0] = factor * 2.0 * (conjD * z).real();
  row[column + 1] = factor * 2.0 * (conjD * I * z).real();
  row[column + 2] = factor * 2.0 * conjD.real();
  row[column + 3] = factor * 2.0 * (conjD * I).real();
}

struct PlanarFlap {
  Index f, g;
  Complex zi, zk;
};

// Prescription energy per interior edge: D_g(z_k) Gamma - D_f(z_k) and D_f(z_i) Gamma - D_g(z_i)
// (Gamma = X_{g,k} / X_{f,k} = X_{f,i} / X_{g,i}).
class PlanarPrescription final : public FlapResiduals<PlanarFlap> {
 public:
  PlanarPrescription(const std::vector<PlanarFlap>& flaps, const std::vector<Complex>& gamma)
      : FlapResiduals(flaps), gamma_(gamma) {}
  int residualsPerBlock() const override { return 4; }
  void evaluate(Index b, const Vector& x, double* residual, double* jacobian) const override {
    const PlanarFlap& p = flaps_[b];
    const Complex G = gamma_[b];
    const Complex r1 = denominator(x, p.g, p.zk) * G - denominator(x, p.f, p.zk);
    const Complex r2 = denominator(x, p.f, p.zi) * G - denominator(x, p.g, p.zi);
    residual[0] = r1.real();
    residual[1] = r1.imag();
    residual[2] = r2.real();
    residual[3] = r2.imag();
    if (!jacobian) return;
    putDenominatorJacobian(jacobian, 8, 0, 0, -1.0, p.zk);
    putDenominatorJacobian(jacobian, 8, 0, 4, G, p.zk);
    putDenominatorJacobian(jacobian, 8, 2, 0, G, p.zi);
    putDenominatorJacobian(jacobian, 8, 2, 4, -1.0, p.zi);
  }

 private:
  const std::vector<Complex>& gamma_;
};

// Compatibility of the shared edge: D_f(z_i) D_f(z_k) - D_g(z_i) D_g(z_k) = 0.
class PlanarCompatibility final : public FlapResiduals<PlanarFlap> {
 public:
  using FlapResiduals::FlapResiduals;
  int residualsPerBlock() const override { return 2; }
  void evaluate(Index b, const Vector& x, double* residual, double* jacobian) const override {
    const PlanarFlap& p = flaps_[b];
    const Complex fi = denominator(x, p.f, p.zi), fk = denominator(x, p.f, p.zk);
    const Complex gi = denominator(x, p.g, p.zi), gk = denominator(x, p.g, p.zk);
    const Complex r = fi * fk - gi * gk;
    residual[0] = r.real();
    residual[1] = r.imag();
    if (!jacobian) return;
    // d(Di Dk) = Dk (zi dc + dd) + Di (zk dc + dd).
    const Eigen::Matrix2d fc = complexMatrix(p.zi * fk + p.zk * fi), fd = complexMatrix(fk + fi);
    const Eigen::Matrix2d gc = complexMatrix(p.zi * gk + p.zk * gi), gd = complexMatrix(gk + gi);
    for (int r2 = 0; r2 < 2; ++r2) {
      for (int c = 0; c < 2; ++c) {
        jacobian[r2 * 8 + c] = fc(r2, c);
        jacobian[r2 * 8 + 2 + c] = fd(r2, c);
        jacobian[r2 * 8 + 4 + c] = -gc(r2, c);
        jacobian[r2 * 8 + 6 + c] = -gd(r2, c);
      }
    }
  }
};

// Exact MC: |D_f(z_k)|^2 - |Gamma|^2 |D_g(z_k)|^2 = 0 and |D_g(z_i)|^2 - |Gamma|^2 |D_f(z_i)|^2 =
// 0.
class PlanarModulus final : public FlapResiduals<PlanarFlap> {
 public:
  PlanarModulus(const std::vector<PlanarFlap>& flaps, const std::vector<Complex>& gamma)
      : FlapResiduals(flaps), gamma_(gamma) {}
  int residualsPerBlock() const override { return 2; }
  void evaluate(Index b, const Vector& x, double* residual, double* jacobian) const override {
    const PlanarFlap& p = flaps_[b];
    const double g2 = std::norm(gamma_[b]);
    const Complex fk = denominator(x, p.f, p.zk), gk = denominator(x, p.g, p.zk);
    const Complex fi = denominator(x, p.f, p.zi), gi = denominator(x, p.g, p.zi);
    residual[0] = std::norm(fk) - g2 * std::norm(gk);
    residual[1] = std::norm(gi) - g2 * std::norm(fi);
    if (!jacobian) return;
    putModulusGradient(jacobian, 0, fk, p.zk, 1.0);
    putModulusGradient(jacobian, 4, gk, p.zk, -g2);
    putModulusGradient(jacobian + 8, 0, fi, p.zi, -g2);
    putModulusGradient(jacobian + 8, 4, gi, p.zi, 1.0);
  }

 private:
  const std::vector<Complex>& gamma_;
};

// A period: the edge vectors z_ab / (D_f(z_a) D_f(z_b)) along one cycle sum to zero.
class PlanarPeriod final : public ResidualSet {
 public:
  PlanarPeriod(const PolygonMesh& mesh, PeriodCycle cycle, const std::vector<Complex>& z)
      : mesh_(mesh), cycle_(std::move(cycle)), z_(z) {}
  Index numBlocks() const override { return 1; }
  int residualsPerBlock() const override { return 2; }
  int nodesPerBlock() const override { return static_cast<int>(cycle_.faces.size()); }
  void blockNodes(Index, Index* nodes) const override {
    std::copy(cycle_.faces.begin(), cycle_.faces.end(), nodes);
  }
  void evaluate(Index, const Vector& x, double* residual, double* jacobian) const override {
    const int K = 4 * nodesPerBlock();
    if (jacobian) std::fill(jacobian, jacobian + 2 * K, 0.0);
    Complex sum = 0.0;
    for (size_t n = 0; n < cycle_.halfedges.size(); ++n) {
      const Index h = cycle_.halfedges[n];
      const Index f = mesh_.halfedgeFace(h);
      const Complex za = z_[mesh_.tail(h)], zb = z_[mesh_.head(h)];
      const Complex Da = denominator(x, f, za), Db = denominator(x, f, zb);
      const Complex E = cycle_.signs[n] * (zb - za) / (Da * Db);
      sum += E;
      if (!jacobian) continue;
      const int column =
          4 * static_cast<int>(std::lower_bound(cycle_.faces.begin(), cycle_.faces.end(), f) -
                               cycle_.faces.begin());
      const Eigen::Matrix2d dc = complexMatrix(-E * (za / Da + zb / Db));
      const Eigen::Matrix2d dd = complexMatrix(-E * (1.0 / Da + 1.0 / Db));
      for (int r = 0; r < 2; ++r) {
        for (int c = 0; c < 2; ++c) {
          jacobian[r * K + column + c] += dc(r, c);
          jacobian[r * K + column + 2 + c] += dd(r, c);
        }
      }
    }
    residual[0] = sum.real();
    residual[1] = sum.imag();
  }

 private:
  const PolygonMesh& mesh_;
  PeriodCycle cycle_;
  const std::vector<Complex>& z_;
};

class PlanarEngine final : public InterpolationEngine {
 public:
  PlanarEngine(const PolygonMesh& mesh, std::vector<Complex> z, std::vector<Complex> w,
               const InterpolationOptions& options)
      : mesh_(mesh), z_(std::move(z)), w_(std::move(w)), options_(options), integrator_(mesh) {
    extract();
    buildProblems();
    fitGlobal();
  }

  PoseSolve solve(double t, const ProgressCallback& progress) override {
    for (size_t e = 0; e < gamma_.size(); ++e) gammaT_[e] = std::exp(t * std::log(gamma_[e]));
    Vector x = identity_;
    leastSquares_->solve(x);
    const SolveReport report = constrained_->solve(x, progress);

    // Corner reciprocals, edge vectors, positions of M'(t).
    const Eigen::MatrixXd edges = averageEdgeVectors(mesh_, 2, [&](Index h) {
      const Index f = mesh_.halfedgeFace(h);
      const Index a = mesh_.tail(h), b = mesh_.head(h);
      const Complex e = (z_[b] - z_[a]) / (denominator(x, f, z_[a]) * denominator(x, f, z_[b]));
      return Eigen::RowVector2d(e.real(), e.imag());
    });
    const Eigen::MatrixXd integrated = integrator_.integrate(edges);

    PoseSolve pose;
    pose.positions = Eigen::MatrixXd::Zero(mesh_.numVertices(), 2);
    for (Index c = 0; c < mesh_.numComponents(); ++c) {
      const std::array<Index, 3>& anchor = anchors_[c];
      std::array<Complex, 3> current, rest;
      for (int n = 0; n < 3; ++n) {
        current[n] = {integrated(anchor[n], 0), integrated(anchor[n], 1)};
        rest[n] = z_[anchor[n]];
      }
      const std::optional<PlanarMobius> back = fitPlanarMobius(current, rest);
      if (!back) continue;  // a collapsed reconstruction: not converged (positions stay 0)
      const PlanarMobius map = planarPower(logGlobal_[c], t) * *back;
      for (Index v : componentVertices_[c]) {
        const Complex p = applyPlanar(map, {integrated(v, 0), integrated(v, 1)});
        pose.positions(v, 0) = p.real();
        pose.positions(v, 1) = p.imag();
      }
    }
    pose.converged = report.converged && pose.positions.allFinite();
    pose.cancelled = report.cancelled;
    pose.iterations = report.iterations;
    pose.energy = report.energy;
    pose.maxConstraintError = report.maxConstraintError;
    return pose;
  }

  Vector errorModulus() const override {
    Vector m(gamma_.size());
    for (size_t e = 0; e < gamma_.size(); ++e) m[e] = std::abs(gamma_[e]);
    return m;
  }
  Vector errorAngle() const override {
    Vector a(gamma_.size());
    for (size_t e = 0; e < gamma_.size(); ++e) a[e] = std::abs(std::arg(gamma_[e]));
    return a;
  }
  const LeastSquaresProblem& reconstructionProblem() const override { return full_; }
  int extractionIterations() const override { return 0; }

 private:
  // Per face the unique Möbius map taking it to its image; signs agree across edges.
  void extract() {
    const Index F = mesh_.numFaces();
    std::vector<PlanarMobius> maps(F);
    for (Index f = 0; f < F; ++f) {
      const Index degree = mesh_.faceDegree(f);
      const std::array<Index, 3> picks{0, degree / 3, (2 * degree) / 3};
      std::array<Complex, 3> from, to;
      for (int n = 0; n < 3; ++n) {
        from[n] = z_[mesh_.faceVertex(f, picks[n])];
        to[n] = w_[mesh_.faceVertex(f, picks[n])];
      }
      const std::optional<PlanarMobius> map = fitPlanarMobius(from, to);
      if (!map) {
        throw IncompatibleMeshesError("face " + std::to_string(f) +
                                      " collapses in the second pose (two of its vertices "
                                      "coincide), so no Möbius map takes it there");
      }
      double size = 0.0;
      for (Index c = 0; c < degree; ++c) {
        size = std::max(size, std::abs(w_[mesh_.faceVertex(f, c)] - to[0]));
      }
      for (Index c = 0; c < degree; ++c) {
        const Index v = mesh_.faceVertex(f, c);
        if (std::abs(applyPlanar(*map, z_[v]) - w_[v]) > kPolygonTolerance * size) {
          throw IncompatibleMeshesError(
              "face " + std::to_string(f) +
              " is not a Möbius image of itself in the second pose "
              "(vertex " +
              std::to_string(v) +
              " breaks the face's cross-ratios), so no piecewise Möbius map relates the poses");
        }
      }
      maps[f] = *map;
    }
    auto corner = [&](Index f, Index v) { return 1.0 / (maps[f](1, 0) * z_[v] + maps[f](1, 1)); };
    alignFaceSigns(
        mesh_,
        [&](Index g, Index f, const Flap& flap) {
          return (corner(g, flap.i) * std::conj(corner(f, flap.i)) +
                  corner(g, flap.k) * std::conj(corner(f, flap.k)))
              .real();
        },
        [&](Index g) { maps[g] = -maps[g]; });
    for (const Flap& flap : mesh_.interiorFlaps()) {
      const Complex gamma = corner(flap.g, flap.k) / corner(flap.f, flap.k);
      checkBranch(flap, std::abs(std::arg(gamma)));
      gamma_.push_back(gamma);
      flaps_.push_back({flap.f, flap.g, z_[flap.i], z_[flap.k]});
    }
    gammaT_ = gamma_;
  }

  void buildProblems() {
    const Index F = mesh_.numFaces();
    identity_ = Vector::Zero(4 * F);
    for (Index f = 0; f < F; ++f) identity_[4 * f + 2] = 1.0;
    for (LeastSquaresProblem* problem : {&prescription_, &full_}) {
      problem->layout.addNodes(F, 4);
      for (Index f : gaugeFaces(mesh_)) problem->layout.fix(f);
      problem->energies.push_back(std::make_unique<PlanarPrescription>(flaps_, gammaT_));
    }
    full_.constraints.push_back(std::make_unique<PlanarCompatibility>(flaps_));
    for (PeriodCycle& cycle : periodCycles(mesh_)) {
      full_.constraints.push_back(std::make_unique<PlanarPeriod>(mesh_, std::move(cycle), z_));
    }
    if (options_.metricConformal) {
      full_.constraints.push_back(std::make_unique<PlanarModulus>(flaps_, gammaT_));
    }
    leastSquares_ = std::make_unique<ConstrainedGaussNewton>(prescription_, leastSquaresOptions(3));
    constrained_ = std::make_unique<ConstrainedGaussNewton>(full_, reconstructionOptions(options_));
  }

  // The global map M0 -> M1 of every component from three anchors, as a logarithm.
  void fitGlobal() {
    std::vector<Vector3> from(z_.size()), to(w_.size());
    for (size_t v = 0; v < z_.size(); ++v) {
      from[v] = Vector3(z_[v].real(), z_[v].imag(), 0.0);
      to[v] = Vector3(w_[v].real(), w_[v].imag(), 0.0);
    }
    componentVertices_ = componentVertexLists(mesh_);
    for (Index c = 0; c < mesh_.numComponents(); ++c) {
      const std::array<Index, 4> a = chooseAnchors(mesh_, c, from, to);
      const std::array<Index, 3> anchor{a[0], a[1], a[2]};
      const std::optional<PlanarMobius> global =
          fitPlanarMobius({z_[anchor[0]], z_[anchor[1]], z_[anchor[2]]},
                          {w_[anchor[0]], w_[anchor[1]], w_[anchor[2]]});
      if (!global) {
        throw IncompatibleMeshesError(
            "vertices " + std::to_string(anchor[0]) + ", " + std::to_string(anchor[1]) + " and " +
            std::to_string(anchor[2]) + " coincide in the second pose: no global Möbius part");
      }
      anchors_.push_back(anchor);
      logGlobal_.push_back(planarLogarithm(*global));
    }
  }

  // A polygon vertex may miss the Möbius image of the face's other vertices by this much,
  // relative to the face size (float32 coordinates round at about 1e-7).
  static constexpr double kPolygonTolerance = 1e-5;

  const PolygonMesh& mesh_;
  std::vector<Complex> z_, w_;
  InterpolationOptions options_;
  EdgeIntegrator integrator_;
  std::vector<PlanarFlap> flaps_;
  std::vector<Complex> gamma_, gammaT_;
  Vector identity_;
  LeastSquaresProblem prescription_, full_;
  std::unique_ptr<ConstrainedGaussNewton> leastSquares_, constrained_;
  std::vector<std::array<Index, 3>> anchors_;
  std::vector<PlanarMobius> logGlobal_;
  std::vector<std::vector<Index>> componentVertices_;
};

}  // namespace

std::unique_ptr<InterpolationEngine> makePlanarEngine(const PolygonMesh& mesh,
                                                      std::vector<Complex> z,
                                                      std::vector<Complex> w,
                                                      const InterpolationOptions& options) {
  return std::make_unique<PlanarEngine>(mesh, std::move(z), std::move(w), options);
}

}  // namespace moebius::detail
