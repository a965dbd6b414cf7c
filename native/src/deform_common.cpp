#include "deform_internal.h"

namespace moebius::detail {

GaussNewtonOptions solverOptions(const DeformOptions& options, int maxIterations) {
  GaussNewtonOptions gn;
  gn.maxIterations = maxIterations;
  gn.constraintTolerance = options.tolerance;
  return gn;
}

ProgressCallback offsetProgress(const ProgressCallback& progress, int offset) {
  if (!progress) return {};
  return [progress, offset](const IterationReport& report) {
    IterationReport shifted = report;
    shifted.iteration += offset;
    return progress(shifted);
  };
}

void solveSecondStage(const LeastSquaresProblem& problem, Vector& x, const DeformOptions& options,
                      StagedSolve& result) {
  const int remaining = options.maxIterations - result.first.iterations;
  result.converged = false;
  if (remaining <= 0) return;
  ConstrainedGaussNewton solver(problem, solverOptions(options, remaining));
  result.second = solver.solve(x, offsetProgress(options.progress, result.first.iterations));
  result.converged = result.second.converged;
  result.cancelled = result.second.cancelled;
}

std::vector<VertexPair> activePairs(const PolygonMesh& mesh, const VertexRoles& roles) {
  std::vector<VertexPair> pairs;
  pairs.reserve(mesh.extendedEdges().size());
  for (const VertexPair& pair : mesh.extendedEdges()) {
    if (!roles.frozen[pair.i] || !roles.frozen[pair.k]) pairs.push_back(pair);
  }
  return pairs;
}

bool faceFrozen(const PolygonMesh& mesh, Index f, const VertexRoles& roles) {
  for (Index c = 0; c < mesh.faceDegree(f); ++c) {
    if (!roles.frozen[mesh.faceVertex(f, c)]) return false;
  }
  return true;
}

}  // namespace moebius::detail
