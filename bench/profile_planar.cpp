// Where the time of a planar AMAP deformation goes: builds the AMAP stage of deform() with the
// library's own (internal) planar problem, solves it through the default Cholesky back end
// wrapped in timers, checks the result against deform(), then times every available back end
// on the first normal matrix.
#include <Eigen/SparseCholesky>
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <memory>
#include <string>
#include <unsupported/Eigen/SparseExtra>
#include <vector>

#include "../native/src/deform_internal.h"
#include "moebius/deform.h"
#include "moebius/mesh.h"
#include "moebius/solver.h"
#include "planar_cases.h"

namespace {

using moebius::Complex;
using moebius::Index;
using moebius::SparseMatrix;
using moebius::Vector;
using Clock = std::chrono::steady_clock;

double since(Clock::time_point start) {
  return std::chrono::duration<double>(Clock::now() - start).count();
}

inline Complex complexAt(const Vector& x, Index node) { return {x[2 * node], x[2 * node + 1]}; }

struct CholeskyStats {
  std::string backEnd;
  double analyzeSeconds = 0.0, factorizeSeconds = 0.0, solveSeconds = 0.0;
  int factorizations = 0, solves = 0;
  SparseMatrix firstMatrix;
};

// Forwards to a back end and times every call.
class TimingCholesky final : public moebius::SparseCholesky {
 public:
  explicit TimingCholesky(std::unique_ptr<moebius::SparseCholesky> inner)
      : inner_(std::move(inner)) {
    stats.backEnd = inner_->name();
  }
  void analyzePattern(const SparseMatrix& lower) override {
    const auto start = Clock::now();
    inner_->analyzePattern(lower);
    stats.analyzeSeconds += since(start);
  }
  bool factorize(const SparseMatrix& lower) override {
    if (stats.factorizations == 0) stats.firstMatrix = lower;  // copied outside the timing
    const auto start = Clock::now();
    const bool ok = inner_->factorize(lower);
    stats.factorizeSeconds += since(start);
    ++stats.factorizations;
    return ok;
  }
  Vector solve(const Vector& rhs) const override {
    const auto start = Clock::now();
    Vector x = inner_->solve(rhs);
    stats.solveSeconds += since(start);
    ++stats.solves;
    return x;
  }
  const char* name() const override { return inner_->name(); }

  mutable CholeskyStats stats;  // solve() is const but counts

 private:
  std::unique_ptr<moebius::SparseCholesky> inner_;
};

struct StageProfile {
  std::string name;
  Index freeVariables = 0;
  Index matrixNonZeros = 0;
  double problemSeconds = 0.0;  // residual sets and the starting point
  double setupSeconds = 0.0;    // solver construction: pattern, block offsets
  moebius::SolveReport report;
  double evaluateSeconds = 0.0;  // one residual evaluation (norms), as in every line-search trial
  int trials = 0;                // residual evaluations of the line searches
  CholeskyStats cholesky;        // copied before the solver (which owns the back end) goes
};

StageProfile runStage(const std::string& name, const moebius::LeastSquaresProblem& problem,
                      const moebius::DeformOptions& options, int maxIterations, Vector& x) {
  StageProfile stage;
  stage.name = name;
  auto owner = std::make_unique<TimingCholesky>(moebius::makeDefaultCholesky());
  const TimingCholesky* cholesky = owner.get();
  moebius::GaussNewtonOptions gn;
  gn.maxIterations = maxIterations;
  gn.constraintTolerance = options.tolerance;
  const auto start = Clock::now();
  moebius::ConstrainedGaussNewton solver(problem, gn, std::move(owner));
  stage.setupSeconds = since(start);
  stage.freeVariables = solver.numFreeVariables();
  const Vector x0 = x;
  stage.report = solver.solve(x);
  stage.cholesky = cholesky->stats;
  stage.matrixNonZeros = stage.cholesky.firstMatrix.nonZeros();
  const auto evaluateStart = Clock::now();
  solver.evaluate(x0);
  stage.evaluateSeconds = since(evaluateStart);
  // A step of length 0.5^k took k + 1 trials (plus one for a second-order correction).
  for (const moebius::IterationReport& it : stage.report.history) {
    // A failed line search halves from 1 down to minStep 1e-8: 28 trials.
    stage.trials += it.eta > 0.0 ? 1 + static_cast<int>(std::lround(-std::log2(it.eta))) : 28;
    if (it.corrected) ++stage.trials;
  }
  return stage;
}

void printStage(const StageProfile& s) {
  const CholeskyStats& c = s.cholesky;
  const int iterations = std::max(1, s.report.iterations);
  // The analysis runs with the first factorisation, inside the solve.
  const double other =
      s.report.solveSeconds - c.analyzeSeconds - c.factorizeSeconds - c.solveSeconds;
  const double norms = s.trials * s.evaluateSeconds;
  // Fill of Eigen's AMD ordering, an estimate of the factor the back end builds.
  Eigen::SimplicialLDLT<SparseMatrix, Eigen::Lower, Eigen::AMDOrdering<int>> symbolic;
  symbolic.analyzePattern(c.firstMatrix);
  const Index factorNonZeros = symbolic.matrixL().nestedExpression().nonZeros();
  std::printf("stage %s: %lld free reals, nnz(lower A) %lld, nnz(L) with Eigen AMD %lld (%.1fx)\n",
              s.name.c_str(), static_cast<long long>(s.freeVariables),
              static_cast<long long>(s.matrixNonZeros), static_cast<long long>(factorNonZeros),
              static_cast<double>(factorNonZeros) / std::max<Index>(1, s.matrixNonZeros));
  std::printf("  problem build %.4f s; solver setup %.4f s (%s analysis %.4f s)\n",
              s.problemSeconds, s.setupSeconds, c.backEnd.c_str(), c.analyzeSeconds);
  std::printf("  solve %.4f s, %d iterations (%s), %.2f ms/iteration\n", s.report.solveSeconds,
              s.report.iterations, s.report.converged ? "converged" : "not converged",
              1000.0 * s.report.solveSeconds / iterations);
  std::printf("    factorize   %8.4f s %5.1f%%  (%d x, %.2f ms each)\n", c.factorizeSeconds,
              100.0 * c.factorizeSeconds / s.report.solveSeconds, c.factorizations,
              1000.0 * c.factorizeSeconds / std::max(1, c.factorizations));
  std::printf("    tri. solves %8.4f s %5.1f%%  (%d x)\n", c.solveSeconds,
              100.0 * c.solveSeconds / s.report.solveSeconds, c.solves);
  std::printf("    residual norms (line search, estimated %d x %.2f ms) %8.4f s %5.1f%%\n",
              s.trials, 1000.0 * s.evaluateSeconds, norms, 100.0 * norms / s.report.solveSeconds);
  std::printf("    rest: assembly of J^T J and gradient, bookkeeping %8.4f s %5.1f%%\n",
              other - norms, 100.0 * (other - norms) / s.report.solveSeconds);
}

void timeBackEnd(std::unique_ptr<moebius::SparseCholesky> factor, const SparseMatrix& lower,
                 int repeat) {
  if (!factor) return;
  const auto start = Clock::now();
  factor->analyzePattern(lower);
  const double analyze = since(start);
  double best = 1e300;
  bool ok = true;
  for (int r = 0; r < repeat; ++r) {
    const auto t = Clock::now();
    ok = factor->factorize(lower) && ok;
    best = std::min(best, since(t));
  }
  std::printf("  %-26s analyse %.4f s, factorize best of %d %.4f s%s\n", factor->name(), analyze,
              repeat, best, ok ? "" : " (FAILED)");
}

}  // namespace

int main(int argc, char** argv) {
  Index faces = 20000;
  std::string generator = "disc", dump;
  int repeat = 3;
  for (int a = 1; a + 1 < argc; a += 2) {
    const std::string arg = argv[a], value = argv[a + 1];
    if (arg == "--faces") {
      faces = std::atoll(value.c_str());
    } else if (arg == "--generator") {
      generator = value;
    } else if (arg == "--repeat") {
      repeat = std::max(1, std::atoi(value.c_str()));
    } else if (arg == "--dump") {
      dump = value;
    } else {
      std::fprintf(stderr,
                   "usage: profile_planar [--faces N] [--generator disc|delaunay] "
                   "[--repeat N] [--dump A.mtx (the MC matrix goes to A.mtx.mc.mtx)]\n");
      return 2;
    }
  }
  const moebius_bench::CaseInput input = moebius_bench::generatedCase(generator, faces);
  auto start = Clock::now();
  const moebius::PolygonMesh mesh(input.positions, input.faces);
  std::printf("%s mesh: %lld vertices, %lld faces, %zu extended edges; PolygonMesh %.4f s\n",
              generator.c_str(), static_cast<long long>(mesh.numVertices()),
              static_cast<long long>(mesh.numFaces()), mesh.extendedEdges().size(), since(start));

  moebius::DeformOptions options;
  options.dimension = moebius::Dimension::Planar;
  const moebius::DeformResult reference = moebius::deform(mesh, input.pins, options);
  std::printf("deform(): %d iterations, %.4f s\n", reference.iterations, reference.seconds);

  // The normalisation of deform(): centroid at 0, twice the RMS distance to it 1, x and y kept.
  const Index V = mesh.numVertices();
  const Eigen::RowVector3d centroid = mesh.positions().colwise().mean();
  const double scale =
      2.0 * std::sqrt((mesh.positions().rowwise() - centroid).rowwise().squaredNorm().mean());
  auto toComplex = [&](double x, double y) {
    return Complex((x - centroid.x()) / scale, (y - centroid.y()) / scale);
  };
  std::vector<Complex> z(V);
  for (Index v = 0; v < V; ++v) z[v] = toComplex(mesh.positions()(v, 0), mesh.positions()(v, 1));

  start = Clock::now();
  moebius::detail::VertexRoles roles;
  roles.pinned.assign(V, 0);
  roles.frozen.assign(V, 0);
  std::vector<Complex> targets = z;
  for (const moebius::Pin& pin : input.pins) {
    roles.pinned[pin.vertex] = 1;
    targets[pin.vertex] = toComplex(pin.target.x(), pin.target.y());
  }
  const moebius::LeastSquaresProblem amap =
      moebius::detail::makePlanarProblem(mesh, z, roles, moebius::DeformMode::Amap, 0.1);
  Vector x(amap.layout.numVariables());
  for (Index v = 0; v < V; ++v) {
    x[2 * v] = 1.0;
    x[2 * v + 1] = 0.0;
    x[2 * (V + v)] = targets[v].real();
    x[2 * (V + v) + 1] = targets[v].imag();
  }
  const double problemSeconds = since(start);
  StageProfile stage = runStage("amap", amap, options, options.maxIterations, x);
  stage.problemSeconds = problemSeconds;
  printStage(stage);
  double difference = 0.0;
  for (Index v = 0; v < V; ++v) {
    const Complex w = complexAt(x, V + v);
    const Complex ref = toComplex(reference.positions(v, 0), reference.positions(v, 1));
    difference = std::max(difference, std::abs(w - ref));
  }
  std::printf("  largest distance to deform()'s result: %.2e of the size\n", difference);
  const SparseMatrix& amapMatrix = stage.cholesky.firstMatrix;

  // The exact MC stage from the AMAP result, started as deform() starts it:
  // e_ik = Y_i z_ik Y_k / (w_k - w_i) on every active pair.
  const moebius::LeastSquaresProblem mc =
      moebius::detail::makePlanarProblem(mesh, z, roles, moebius::DeformMode::MetricConformal, 0.1);
  const std::vector<moebius::VertexPair> pairs = moebius::detail::activePairs(mesh, roles);
  Vector xe(mc.layout.numVariables());
  xe.head(x.size()) = x;
  for (size_t p = 0; p < pairs.size(); ++p) {
    const Index i = pairs[p].i, k = pairs[p].k;
    const Complex image = complexAt(x, i) * (z[k] - z[i]) * complexAt(x, k);
    const Complex edge = complexAt(x, V + k) - complexAt(x, V + i);
    const Complex e = std::abs(edge) > 0.0 ? image / edge : Complex(1.0, 0.0);
    xe[2 * (2 * V + static_cast<Index>(p))] = e.real();
    xe[2 * (2 * V + static_cast<Index>(p)) + 1] = e.imag();
  }
  StageProfile exact =
      runStage("mc", mc, options, options.maxIterations - stage.report.iterations, xe);
  printStage(exact);
  moebius::DeformOptions mcOptions = options;
  mcOptions.mode = moebius::DeformMode::MetricConformal;
  const moebius::DeformResult mcReference = moebius::deform(mesh, input.pins, mcOptions);
  double exactDifference = 0.0;
  for (Index v = 0; v < V; ++v) {
    const Complex ref = toComplex(mcReference.positions(v, 0), mcReference.positions(v, 1));
    exactDifference = std::max(exactDifference, std::abs(complexAt(xe, V + v) - ref));
  }
  std::printf("  largest distance to deform()'s MC result: %.2e of the size\n", exactDifference);
  std::printf("standalone factorisations of the first MC normal matrix (%lld x %lld):\n",
              static_cast<long long>(exact.cholesky.firstMatrix.rows()),
              static_cast<long long>(exact.cholesky.firstMatrix.cols()));
  timeBackEnd(moebius::makeEigenCholesky(), exact.cholesky.firstMatrix, repeat);
  timeBackEnd(moebius::makeCholmodCholesky(), exact.cholesky.firstMatrix, repeat);

  std::printf("standalone factorisations of the first AMAP normal matrix (%lld x %lld):\n",
              static_cast<long long>(amapMatrix.rows()), static_cast<long long>(amapMatrix.cols()));
  timeBackEnd(moebius::makeEigenCholesky(), amapMatrix, repeat);
  timeBackEnd(moebius::makeCholmodCholesky(), amapMatrix, repeat);
  timeBackEnd(moebius::makeComplexStructuredCholesky(), amapMatrix, repeat);
  if (!dump.empty()) {
    Eigen::saveMarket(amapMatrix, dump, Eigen::Symmetric);
    const std::string mcDump = dump + ".mc.mtx";
    Eigen::saveMarket(exact.cholesky.firstMatrix, mcDump, Eigen::Symmetric);
    std::printf("wrote %s and %s\n", dump.c_str(), mcDump.c_str());
  }
  return 0;
}
