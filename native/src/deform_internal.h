// Internal pieces of the deformation shared by the planar and the space solvers.
#pragma once

#include <functional>
#include <memory>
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
  /// Whether every vertex of `vertices` keeps its position (their constraints have no unknown).
  template <typename Vertices>
  bool fixedPositions(const Vertices& vertices) const {
    for (Index v : vertices) {
      if (!fixedPosition(v)) return false;
    }
    return true;
  }
};

GaussNewtonOptions solverOptions(const DeformOptions& options, int maxIterations);
// The exact stage's (MC, IAP): solverOptions that end at the constrained minimiser. Their SQP
// steps begin at kEdgeKktStart where the constraints are the edges' alone; moving polygons'
// cross-ratio rows (`polygons`) keep GaussNewtonOptions' 1e-4.
GaussNewtonOptions exactSolverOptions(const DeformOptions& options, int maxIterations,
                                      bool polygons);
/// The exact stages' constraint error where the SQP steps take over from the penalty path when
/// the constraints are the edges' MC or IAP conditions alone. From there the steps reach the
/// minimiser in fewer iterations than the path's further halvings of alpha would take (spot_pull
/// ED MC 27 -> 21, cow_twist 25 -> 23, sphere_1k 29 -> 24, sphere_10k 33 -> 25, cheburashka 27
/// -> 23, woody MC 42 -> 23 and IAP 35 -> 21). From 0.1 a pulled sphere_1k's first step left the
/// constraints to 1.7 and its steps wandered for 12 iterations (31 in all); from 0.3 spot's did
/// (27). With polygons they wandered and gave up from 0.1 (quad_band_1600 ED MC 67 -> 108), as did
/// CV's (its first stage; spot CV MC 17 -> 63).
constexpr double kEdgeKktStart = 3e-2;
/// The extended edges with at least one vertex that is not frozen.
std::vector<VertexPair> activePairs(const PolygonMesh& mesh, const VertexRoles& roles);
/// The exact stages' condition on the edge between two hard-pinned vertices i, k involves their
/// reciprocals alone: MC keeps log|Y_i| + log|Y_k| = log(|w_k - w_i| / |z_k - z_i|), IAP
/// arg Y_i + arg Y_k = arg((w_k - w_i) / (z_k - z_i)) mod pi (`period` pi; 0 for MC). Closed
/// loops of pinned edges make some of these combinations of the others; targets rounded in a
/// file or to Blender's float32 then contradict them by the round-off, and no solve meets them
/// all. `value(p)` gives that right-hand side for pair p (asked only when both ends are pinned
/// and neither is frozen; an empty `value` keeps every condition). Returns the indices of the pairs
/// whose condition stays: all but those that follow from the earlier ones and that the targets meet
/// to `tolerance` (dropping them keeps the feasible set up to the round-off). A larger
/// contradiction stays for the solve to report.
std::vector<Index> keptPinnedConditions(const std::vector<VertexPair>& pairs,
                                        const VertexRoles& roles,
                                        const std::function<double(size_t)>& value, double period,
                                        double tolerance);
/// Pin targets inconsistent by less than this (relative lengths, radians) count as round-off.
inline constexpr double kPinnedRoundOff = 1e-4;

/// True when every vertex of face f is frozen, so the face takes no part in the solve.
bool faceFrozen(const PolygonMesh& mesh, Index f, const VertexRoles& roles);
/// Whether face f gets cross-ratio constraints: four or more corners, not all frozen.
bool constrainedPolygon(const PolygonMesh& mesh, Index f, const VertexRoles& roles);
/// The faces that get cross-ratio constraints (constrainedPolygon).
Index constrainedPolygons(const PolygonMesh& mesh, const VertexRoles& roles);
/// Shifts the iteration numbers a later stage reports by the iterations of the earlier ones.
ProgressCallback offsetProgress(const ProgressCallback& progress, int offset);
/// One report for two solves run one after the other: `later`'s outcome, both histories (later's
/// iterations numbered on), summed iterations and times.
SolveReport chained(const SolveReport& earlier, const SolveReport& later);

/// Whether a drag's constrained previews keep their energy weight from update to update
/// (GaussNewtonOptions::trackingAlphaFloor), decided by what the first stage's factorisations
/// cost. Restarting every update at alpha0 keeps the previews far from the constraints
/// (12 % of the size from the converged shape after 30 updates on suzanne CV); keeping
/// the weight down to kTrackingAlphaFloor (0.1 %) refactorises nearly every update, worth it
/// while a factorisation fits an interactive update, not on beast's 8 to 10 s ones.
class PreviewTracking {
 public:
  /// The floor for a chord-step solve with `solver` (0: every update starts at alpha0). Decided
  /// once, at the first call after the solver factorised, so a drag keeps one policy throughout.
  double floor(const ConstrainedGaussNewton& solver);

 private:
  bool decided_ = false;
  double floor_ = 0.0;
};
/// The lowest energy weight a tracking preview starts an update at (bench/RESULTS.md).
inline constexpr double kTrackingAlphaFloor = 1e-3;
/// Factorisations up to this long let the previews track (updates at 10 per second or more).
inline constexpr double kTrackingFactorizationSeconds = 0.1;
/// Conjugate-gradient iterations of a drag preview's chord step where the plain one fails
/// (GaussNewtonOptions::chordKrylovIterations): bench_drag's 10k-face drags then take no
/// refactorisation of about 0.2 s in 60 updates instead of 3 or 4 (bench/RESULTS.md). Cold
/// solves keep plain chord steps: far from the minimiser the steps are long and change the
/// matrix a lot (a first version that took every chord step by conjugate gradients, even those
/// short of their tolerance, turned a pulled sphere's 20-iteration AMAP into more than 80).
inline constexpr int kPreviewKrylovIterations = 4;
/// Earlier solves on the kept factorisation whose span a drag preview's chord step tries first
/// (GaussNewtonOptions::chordSubspaceSize): most updates of a drag then take no substitution
/// (bench/RESULTS.md, "Chord steps from earlier solves").
inline constexpr int kPreviewSubspaceSize = 6;

/// Result of a solve in normalised coordinates.
struct StagedSolve {
  SolveReport first;   ///< AMAP
  SolveReport second;  ///< the exact MC or IAP stage (empty for AMAP)
  bool converged = false;
  bool cancelled = false;
  bool relaxedPreview = false;  ///< `first` is a relaxed preview's (PreviewProblem::Relaxed)
};

/// Where a session's two stages stand for its current targets, so that a call with the same
/// targets (a Deformer budget ran out) goes on with the stage the last call stopped in.
class StageProgress {
 public:
  /// With each call's targets: other targets start both stages afresh.
  void setTargets(bool same) {
    continuing_ = same;
    if (!same) {
      firstConverged_ = false;
      exact_ = Exact::NotRun;
    }
  }
  /// The last call had these targets: a first-stage solve resumes its energy weight.
  bool continuing() const { return continuing_; }
  /// The first stage converged and the exact one stopped short: this call resumes the latter.
  bool resumesExact(bool exactStage) const {
    return exactStage && continuing_ && firstConverged_ && exact_ == Exact::Stopped;
  }
  /// The first stage converged on the last iteration of a budget (or in a preview) and the
  /// exact one has not run since: this call starts the latter from its result.
  bool startsExact(bool exactStage) const {
    return exactStage && continuing_ && firstConverged_ && exact_ == Exact::NotRun;
  }
  void firstStageEnded(bool converged) {
    firstConverged_ = converged;
    exact_ = Exact::NotRun;
  }
  /// Runs the exact stage in `result.second` from xe for `iterations` (numbered after `done`),
  /// resuming the solver's last run when `resume`; keeps the iterate for a later resume.
  void solveExact(ConstrainedGaussNewton& solver, Vector xe, int iterations, int done, bool resume,
                  const ProgressCallback& progress, StagedSolve& result);
  /// The exact stage's last iterate.
  const Vector& exactIterate() const { return exactIterate_; }

 private:
  /// The exact stage since the first stage last ended.
  enum class Exact { NotRun, Stopped, Converged };
  bool continuing_ = false;
  bool firstConverged_ = false;
  Exact exact_ = Exact::NotRun;
  Vector exactIterate_;
};

/// A solve kept between calls: problems and solvers built once (patterns analysed once), the
/// last AMAP iterate kept as the start of the next call. Positions are normalised; planar
/// sessions read and write (Re z, Im z, 0).
class SolveSession {
 public:
  virtual ~SolveSession() = default;
  /// New targets (#V): positions of the pinned and frozen vertices, and the soft targets.
  virtual void setTargets(const std::vector<Vector3>& targets) = 0;
  /// Stage 1 (AMAP, or the whole CV solve) from the last iterate with at most `iterations`;
  /// then, when `exact` and it converged, the exact MC/IAP stage from its result with the
  /// iterations left. `chord`: stage 1 may reuse its last factorisation (chord steps).
  /// `releaseFirst`: stage 1's factorisation is freed before the exact stage runs
  /// (SolveBudget::releaseFirstStage). `preview`: what a chord-step solve solves
  /// (SolveBudget::preview; sessions without polygons in space ignore it).
  virtual StagedSolve solve(const DeformOptions& options, int iterations, bool exact, bool chord,
                            bool releaseFirst, PreviewProblem preview,
                            const ProgressCallback& progress) = 0;
  /// #V positions of the last solve.
  virtual std::vector<Vector3> positions() const = 0;
  virtual SpaceSystem system() const { return SpaceSystem::Auto; }
  /// Whether chord-step solves with `preview` solve the relaxed problem (Deformer's).
  virtual bool relaxesPreviews(PreviewProblem) const { return false; }
};

/// The planar ED problem: AMAP (+ inversion) energies, soft pins, polygon cross-ratio
/// constraints and, with `exactMode` MC or IAP, edge deviations e with their constraints.
/// Fixed positions and frozen vertices are fixed nodes; blocks touching only frozen vertices
/// are left out. `targets` (#V, or empty without soft pins) holds the soft pins' targets and
/// must outlive the problem; the hard pins' targets in it decide which pinned edges keep their
/// shape condition (exactShapedEdges; all of them when it is empty).
LeastSquaresProblem makePlanarProblem(const PolygonMesh& mesh, const std::vector<Complex>& z,
                                      const VertexRoles& roles, DeformMode exactMode,
                                      double alphaInversion,
                                      const std::vector<Complex>& targets = {});
/// The indices into `pairs` whose deviation keeps the mode's shape (|e| = 1 for MC, e real for
/// IAP): all but the pinned edges whose condition the others imply (keptPinnedConditions),
/// judged with the hard pins' `targets` (#V; empty: all pairs).
std::vector<Index> exactShapedEdges(const std::vector<VertexPair>& pairs,
                                    const std::vector<Complex>& z, const VertexRoles& roles,
                                    DeformMode mode, const std::vector<Complex>& targets);
/// The same for the space ED system's exact MC (q: #V normalised rest positions).
std::vector<Index> exactShapedEdges(const std::vector<VertexPair>& pairs,
                                    const std::vector<Vector3>& q, const VertexRoles& roles,
                                    const std::vector<Vector3>& targets);

/// z: #V normalised complex rest positions; targets and start (#V, start may be empty for the
/// rest shape) as (Re, Im, 0).
std::unique_ptr<SolveSession> makePlanarSession(const PolygonMesh& mesh, std::vector<Complex> z,
                                                VertexRoles roles, const DeformOptions& options,
                                                double alphaInversion,
                                                const std::vector<Vector3>& targets,
                                                const std::vector<Vector3>& start);

/// The quaternionic problem in the corner-variable (CV) or the vertex-reciprocal (ED) system.
/// ED with `polygonFaces` false leaves out the cross-ratio constraints of faces with more than
/// three vertices (and their conjugators): unconstrained AMAP over the extended edges.
/// CV exact MC with `pinnedPairScales` (pinnedPairScales' vector, which must outlive the
/// problem and is read at every evaluation) scales each compatibility block's w_b - w_a by it.
LeastSquaresProblem makeSpaceProblem(const PolygonMesh& mesh, const std::vector<Vector3>& q,
                                     const VertexRoles& roles, SpaceSystem system,
                                     DeformMode exactMode, double alphaInversion,
                                     const std::vector<Vector3>& targets = {},
                                     bool polygonFaces = true,
                                     const std::vector<double>* pinnedPairScales = nullptr);
/// CV exact MC: the compatibility of two hard-pinned corners a, b of a face fixes |X_a| |X_b| =
/// |w_b - w_a| / |q_b - q_a|, and the equal moduli around each vertex tie the corners of
/// neighbouring faces together. Pinned triangles sharing vertices close loops of these
/// conditions, which targets rounded in a file or to float32 contradict by ~1e-8 (cow_twist:
/// constraints stuck at 4e-9 to 1.2e-8), so no solve meets them all. Returns per compatibility
/// block (makeSpaceProblem's order) the factor for its target difference: exp(s_a + s_b -
/// log ratio) on triangles between two pins, with s the least-squares log conformal factors of
/// the pins of its cluster (pinned vertices joined by such pairs) when every pair of the cluster
/// is fitted to kPinnedRoundOff, and 1 elsewhere (a larger contradiction stays for the solve to
/// report; fully pinned polygons have their fitted Möbius targets). With the factors the
/// conditions are consistent, and the positions stay the pins'.
/// The pairs depend on the roles alone (pinnedTrianglePairs, once per solve session); the fit
/// on the targets (pinnedPairScales, whenever they change).
struct PinnedTrianglePairs {
  size_t numBlocks = 0;  // every compatibility block
  Index numVertices = 0;
  std::vector<size_t> blocks;        // those of triangles between two hard pins
  std::vector<VertexPair> vertices;  // their vertices
};
PinnedTrianglePairs pinnedTrianglePairs(const PolygonMesh& mesh, const VertexRoles& roles);
std::vector<double> pinnedPairScales(const PinnedTrianglePairs& pairs,
                                     const std::vector<Vector3>& q,
                                     const std::vector<Vector3>& targets);

/// q, targets and start: #V normalised positions (start may be empty for the rest shape).
std::unique_ptr<SolveSession> makeSpaceSession(const PolygonMesh& mesh, std::vector<Vector3> q,
                                               VertexRoles roles, const DeformOptions& options,
                                               double alphaInversion,
                                               const std::vector<Vector3>& targets,
                                               const std::vector<Vector3>& start);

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
