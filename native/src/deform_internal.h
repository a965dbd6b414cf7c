// Internal pieces of the deformation shared by the planar and the space solvers.
#pragma once

#include <vector>

#include "moebius/algebra.h"
#include "moebius/deform.h"
#include "moebius/solver.h"

namespace moebius::detail {

/// What each vertex may do in a solve: pinned vertices keep their target position, frozen ones
/// (outside the region, unused, or alone in an unpinned component) keep everything at rest.
struct VertexRoles {
  std::vector<char> pinned;  // hard pins
  std::vector<char> frozen;
  /// Per vertex the scaled weight of its soft pin (0: none); its target is in `targets`.
  std::vector<double> softWeight;
  bool fixedPosition(Index v) const { return pinned[v] || frozen[v]; }
};

GaussNewtonOptions solverOptions(const DeformOptions& options, int maxIterations);
/// The extended edges with at least one vertex that is not frozen.
std::vector<VertexPair> activePairs(const PolygonMesh& mesh, const VertexRoles& roles);
/// True when every vertex of face f is frozen, so the face takes no part in the solve.
bool faceFrozen(const PolygonMesh& mesh, Index f, const VertexRoles& roles);
/// Shifts the iteration numbers a later stage reports by the iterations of the earlier ones.
ProgressCallback offsetProgress(const ProgressCallback& progress, int offset);

/// Result of a solve in normalised coordinates.
struct StagedSolve {
  SolveReport first;   ///< AMAP
  SolveReport second;  ///< the exact MC or IAP stage (empty for AMAP)
  bool converged = false;
  bool cancelled = false;
};

/// Runs the exact stage from x with the iterations the first stage left and records it.
void solveSecondStage(const LeastSquaresProblem& problem, Vector& x, const DeformOptions& options,
                      StagedSolve& result);

/// Solves the planar problem: z are the rest positions and `targets` hold the positions of the
/// pinned or frozen vertices (both normalised, #V complex).
struct PlanarSolve : StagedSolve {
  std::vector<Complex> positions;
};

/// The planar least-squares problem: AMAP (+ inversion) energies, polygon cross-ratio
/// constraints and, with `exactMode` MC or IAP, edge deviations e with their constraints.
/// Fixed positions and frozen vertices are fixed nodes; blocks touching only frozen vertices
/// are left out.
/// `targets` (#V, or empty without soft pins) holds the soft pins' targets.
LeastSquaresProblem makePlanarProblem(const PolygonMesh& mesh, const std::vector<Complex>& z,
                                      const VertexRoles& roles, DeformMode exactMode,
                                      double alphaInversion,
                                      const std::vector<Complex>& targets = {});

/// `start`: #V start positions of the free vertices, or empty for the rest shape.
PlanarSolve solvePlanar(const PolygonMesh& mesh, const std::vector<Complex>& z,
                        const std::vector<Complex>& targets, const VertexRoles& roles,
                        const DeformOptions& options, double alphaInversion,
                        const std::vector<Complex>& start = {});

/// The same in space: q and targets are normalised 3D positions.
struct SpaceSolve : StagedSolve {
  std::vector<Vector3> positions;
  SpaceSystem system = SpaceSystem::CornerVariables;  ///< the one used
};

/// The quaternionic problem in the corner-variable (CV) or the vertex-reciprocal (ED) system.
LeastSquaresProblem makeSpaceProblem(const PolygonMesh& mesh, const std::vector<Vector3>& q,
                                     const VertexRoles& roles, SpaceSystem system,
                                     DeformMode exactMode, double alphaInversion,
                                     const std::vector<Vector3>& targets = {});

SpaceSolve solveSpace(const PolygonMesh& mesh, const std::vector<Vector3>& q,
                      const std::vector<Vector3>& targets, const VertexRoles& roles,
                      const DeformOptions& options, double alphaInversion,
                      const std::vector<Vector3>& start = {});

/// Per vertex a complex reciprocal Y with Y_i z_ik Y_k close to w_k - w_i around it (a local
/// similarity fit, square-rooted), signs made consistent breadth-first over the edges.
std::vector<Complex> planarReciprocalsFromShape(const PolygonMesh& mesh,
                                                const std::vector<Complex>& z,
                                                const std::vector<Complex>& w);
/// The same with quaternions: conj(Y_i) q_ik Y_k close to w_k - w_i.
std::vector<Quaternion> spaceReciprocalsFromShape(const PolygonMesh& mesh,
                                                  const std::vector<Vector3>& q,
                                                  const std::vector<Vector3>& w);

}  // namespace moebius::detail
