// Handle-based piecewise Möbius deformation (paper section 6).
#pragma once

#include <memory>
#include <string>
#include <vector>

#include "moebius/mesh.h"
#include "moebius/solver.h"
#include "moebius/types.h"

namespace moebius {

enum class DeformMode {
  Amap,               ///< as-Möbius-as-possible with inversion control
  MetricConformal,    ///< exact MC: length cross-ratios of every interior edge kept
  IntersectionAngle,  ///< exact IAP (planar only): circumcircle intersection angles kept
};

enum class Dimension {
  Auto,    ///< planar when every vertex and pin target lies in one plane, else space
  Planar,  ///< complex-plane solve (2D)
  Space,   ///< quaternionic solve (3D)
};

/// Unknowns of a space (3D) solve.
enum class SpaceSystem {
  Auto,             ///< ED for triangle meshes, CV when the mesh has larger faces
  CornerVariables,  ///< CV: a quaternion per face corner, compatibility as hard constraints
  /// ED: a quaternion per vertex (the fast path on triangle meshes); larger faces keep their
  /// quaternionic cross-ratios as hard constraints, which converge on moderate moves but not on
  /// beast_pull's (Auto keeps CV for polygon meshes)
  EdgeDeviation,
};

/// "auto", "cv" or "ed": how the CLI's --system, Python's system= and their reports spell it.
const char* spaceSystemName(SpaceSystem system);
/// The system `name` spells (spaceSystemName's inverse); false, `system` untouched, for any
/// other text.
bool parseSpaceSystem(const std::string& name, SpaceSystem& system);

/// What the drag previews (SolveBudget::chordSteps) of a polygon mesh in space solve.
enum class PreviewProblem {
  /// Relaxed on meshes with at least kRelaxedPreviewPolygons faces of four or more corners,
  /// Full on smaller ones
  Auto,
  /// The solve's own first stage (CV: compatibility as hard constraints, so every polygon
  /// moves by one Möbius map during the drag too)
  Full,
  /// ED AMAP over the extended edges (edges and face diagonals) without the polygons'
  /// cross-ratio constraints: nearly the shape of a drag on the mesh's triangles, at about
  /// the cost of one (beast's median update 321 -> 32 ms), its polygons only nearly Möbius
  /// until a solve without chord steps solves the mode's problem (bench/RESULTS.md)
  Relaxed,
};

/// PreviewProblem::Auto's threshold, counting the faces that move (not those of a region
/// solve's frozen part). Median Full (CV) updates: a circular quad band of 8k faces
/// 24 ms, spot split into 17.6k quads 92 ms, beast (32k) 321 ms; Relaxed: 7, 19 and 32 ms.
inline constexpr Index kRelaxedPreviewPolygons = 8000;

/// "auto", "full" or "relaxed": how Python's preview= and bench_drag's --preview spell it.
const char* previewProblemName(PreviewProblem preview);
/// The preview problem `name` spells (previewProblemName's inverse); false, `preview` untouched,
/// for any other text.
bool parsePreviewProblem(const std::string& name, PreviewProblem& preview);

struct DeformOptions {
  DeformMode mode = DeformMode::Amap;
  Dimension dimension = Dimension::Auto;
  /// Inversion control alpha_inv; negative picks the paper's default (0.1 planar, 0.5 space).
  double alphaInversion = -1.0;
  int maxIterations = 200;
  /// Constraint tolerance, relative (residuals are made dimensionless).
  double tolerance = 1e-10;
  SpaceSystem system = SpaceSystem::Auto;
  /// Region solve: only vertices within this many edge rings of a pin move (-1: whole mesh).
  int regionRings = -1;
  /// Region solve: only these vertices move (empty: no restriction). With regionRings too, a
  /// vertex moves when it is in either. Vertices outside stay exactly at rest.
  std::vector<Index> regionVertices;
  /// #V by 3 start shape for the free vertices (empty: the rest shape); the reciprocals start
  /// from local similarity fits to it. Projection starts from the shape it projects.
  Positions start;
  /// The exact stage (MC, IAP) ends at the constrained minimiser of the energy (a KKT point,
  /// by SQP steps once the constraints are met to 3e-2, or to 1e-4 where polygons move and in
  /// CV's one stage) instead of where the falling energy weight freezes it: the same result, to
  /// round-off, at any scale of the input and from any start (spot_pull ED MC: 2.9e-6 ->
  /// 1.7e-15 of the size between the copies scaled by 1e-6 and 1e6), at the energy's
  /// constrained minimum, in fewer iterations (spot 32 -> 20, cow_twist 32 -> 22; woody MC
  /// 36 -> 19 to a third of the path's energy, woody IAP 36 -> 19; CV MC, one stage, on a
  /// pulled sphere 6.4e-8 -> 2e-16, cow_twist 21 -> 14). Where the SQP steps leave
  /// the constraints (an error above 1, or above 10 where they begin at 3e-2: large random pulls)
  /// they give up after a few and the path's own end is the result (bench/RESULTS.md). CV AMAP ends
  /// the same way where the faces that move are all triangles (a pulled sphere's copies 2.4e-7 ->
  /// 2e-16 apart, spot 20 -> 14 iterations); with polygons, where that phase gave up, at its path's
  /// end. false: the path's end.
  bool endAtConstrainedMinimiser = true;
  ProgressCallback progress;
};

struct DeformResult {
  Positions positions;  ///< #V by 3 deformed positions (unreferenced vertices unchanged)
  bool converged = false;
  bool cancelled = false;
  /// Some edge collapsed to (relatively) zero length: the constraints may hold on a degenerate
  /// shape, so the result does not count as converged.
  bool degenerate = false;
  /// The positions are a relaxed preview's (SolveBudget::preview): converged, the energy and
  /// the constraint error (none) are that problem's; the polygons are not yet one Möbius map
  /// each.
  bool relaxedPreview = false;
  /// The first collapsed vertex pair (an edge or a face diagonal) when degenerate, else -1s.
  Index collapsedVertices[2] = {-1, -1};
  /// The iteration or time budget ran out first (Deformer::solve); a later call continues.
  /// False when a stage stalled or its factorisation failed: no budget helps there.
  bool budgetExhausted = false;
  /// Not converged with the whole iteration allowance: where the result is furthest from the
  /// mode's exact condition, as an interior edge (MC, IAP: its two vertices) or a polygon face
  /// (its cross-ratios), with that error (measureDeformation's); -1 where it does not apply.
  Index worstEdge[2] = {-1, -1};
  Index worstFace = -1;
  double worstError = 0.0;
  Dimension dimension = Dimension::Planar;  ///< the one used
  SpaceSystem system = SpaceSystem::Auto;   ///< the one used in space (Auto when planar)
  int iterations = 0;                       ///< over all stages
  double seconds = 0.0;
  double energy = 0.0;              ///< AMAP energy of the result (normalised units)
  double maxConstraintError = 0.0;  ///< relative
  double maxPinError = 0.0;         ///< hard pins, in the input's units
  double maxSoftPinError = 0.0;     ///< largest distance of a soft pin to its target
  double rmsSoftPinError = 0.0;     ///< root mean square of the soft pins' distances
  /// Every iteration of every stage. A budget that stopped inside an exact stage's end phase,
  /// farther from the constraints than where the phase began, returns that start: the last
  /// entry is then the phase's iterate, and maxConstraintError the start's.
  std::vector<IterationReport> history;
};

/// Why a solve does not count as a result, worded for users (the CLI's exit-3 message and the
/// Python exceptions): cancelled, degenerate (naming the collapsed vertices) or not converged
/// (with the constraint error against `tolerance`); empty when it converged.
std::string failureMessage(const DeformResult& result, double tolerance);

/// Checks pins against the mesh: vertex in range and referenced, finite target, weight positive
/// (infinite = hard), no vertex pinned twice differently (exact duplicates are merged). Throws
/// InvalidPinsError.
std::vector<Pin> validatePins(const PolygonMesh& mesh, const std::vector<Pin>& pins);

/// True when every referenced vertex lies in one plane (relative tolerance 1e-9 of the size).
bool isPlanar(const PolygonMesh& mesh);

/// Deforms `mesh` so that every pinned vertex reaches its target exactly.
///
/// Planar meshes are solved in the complex plane with the ED system (vertex reciprocals Y,
/// positions w, edge deviations e for exact MC/IAP); polygon faces keep their cross-ratios, so
/// each moves by one Möbius map. Other meshes are solved with quaternions (paper section 5): the
/// CV system (a reciprocal per face corner, compatibility of every vertex pair of a face as hard
/// constraints, so every polygon moves by one Möbius map) or the ED system (a reciprocal per
/// vertex; a polygon's cross-ratios are hard constraints up to a conjugating unit quaternion per
/// vertex quadruple, a circular polygon's in the frame of its circle, 3n - 9 rows for n corners
/// with no conjugator). Exact MC keeps the modulus of the reciprocals equal around every vertex
/// (CV) or the edge deviations unit (ED); IAP is planar only (paper 5.2). Where polygons move, a
/// cold solve without a start shape begins, in either system, from the ED AMAP over the extended
/// edges without the polygons' constraints (faces nearly Möbius, a Möbius image exactly).
/// A component without pins stays where it is; one with a single pin translates. Hard pins
/// (Pin::weight infinite) are met exactly, soft pins are least-squares pulls (see Pin).
/// Throws InvalidPinsError, InvalidArgumentError or UnsupportedError.
DeformResult deform(const PolygonMesh& mesh, const std::vector<Pin>& pins,
                    const DeformOptions& options = {});

/// Limits of one Deformer::solve call.
struct SolveBudget {
  int maxIterations = -1;  ///< at most this many iterations (<= 0: options.maxIterations)
  /// Stop after the iteration that passes this, or before one that would pass it if it took as
  /// long as the last (<= 0: no limit). The first iteration always runs.
  double maxSeconds = -1.0;
  /// Run the exact MC/IAP stage after AMAP converges; false previews with AMAP (for drags in an
  /// exact mode, the result then reports the AMAP stage) and keeps the exact stage for the
  /// release. CV solves have no separate AMAP stage: false skips only the end phase that ends
  /// CV MC (and CV AMAP on triangles) at the constrained minimiser, so they stop at the path's
  /// end (DeformOptions::endAtConstrainedMinimiser).
  bool exactStage = true;
  /// Reuse the last factorisation while its steps stay good (chord steps, see
  /// GaussNewtonOptions::chordSteps): much cheaper updates for small target moves; on 3D
  /// triangle meshes (ED AMAP, no constraints) their solves use the factor rounded to single
  /// precision (GaussNewtonOptions::singlePrecisionChords, half the memory traffic), elsewhere
  /// only their conjugate-gradient steps do (singlePrecisionKrylov), and the next solve without
  /// chord steps factorises afresh. Where the first stage's factorisation
  /// takes under 0.1 s, its constrained previews (polygon meshes) also keep their energy weight
  /// from call to call (GaussNewtonOptions::trackingAlphaFloor), so they settle on the
  /// constraints as the drag goes; a later call without chord steps starts the weight afresh
  /// from the last iterate, so the release ends where a cold solve does.
  bool chordSteps = false;
  /// What chord-step solves of a polygon mesh in space solve. A Relaxed preview keeps its own
  /// iterate and factorisation (started from the last solve's shape, a vertex taking the mean
  /// of its corners' reciprocals); the next solve without chord steps starts the mode's problem
  /// where a cold solve starts, so it ends there (bit for bit in the tests; from the preview's
  /// shape beast's release took as long and lay 1.5e-8 of the size off). Planar meshes and
  /// triangle meshes ignore it.
  PreviewProblem preview = PreviewProblem::Auto;
  /// Free the first stage's factorisation (AMAP before an exact stage) once it converged,
  /// before the exact stage factorises: the peak memory of the exact solve drops by that
  /// factor (989 to 761 MiB for a planar 100k-face MC solve), the result does not change. A
  /// later call that runs the first stage again analyses and factorises it afresh instead of
  /// taking chord steps on it (the same end, to the tolerances). deform() sets it. It also
  /// frees the relaxed previews' problem and factorisation, if any (the next preview builds
  /// them afresh, from the last solve's shape).
  bool releaseFirstStage = false;
  /// These iterations are the last the caller allows (the slice of a longer solve that reaches
  /// its iteration cap): running out of them without convergence is a final answer, which
  /// names the worst element as an unbudgeted call does.
  bool endsAllowance = false;
  /// Start from where a cold deform() with these targets starts (the solver rebuilt, the last
  /// iterate dropped): the solve then takes deform()'s path and ends where it ends, bit for
  /// bit, which warm starts only promise to the tolerances (the exact stages' end point moves
  /// with the start). Costs a setup, and the old and new solver are held together meanwhile.
  bool cold = false;
};

/// A deformation kept between solves for interactive use: the topology, the roles of the
/// vertices, the assembled problems with their sparsity patterns (analysed at their first
/// factorisation, then kept) and the last iterate. Each solve with new targets starts from the last
/// AMAP iterate; a budget returns the best iterate so far and the next call with the same targets
/// continues the stage it stopped in, with the same energy weight (calls of a few iterations each
/// reach what one unbudgeted call reaches). A converged solve equals a cold deform() with the same
/// targets up to where the start moves the end point (AMAP: to its tolerances; the exact stages
/// restart from the AMAP result, and their end point can move by 1e-5 of the size with it; ED on
/// polygon meshes freezes its energy short of the minimiser, the point depending on the path by
/// up to 1e-2 of the size after a drag); a solve with SolveBudget::cold equals deform() bit for
/// bit.
/// The mesh must outlive the Deformer; not thread-safe per object.
class Deformer {
 public:
  /// As deform(); the pins' vertices and weights are fixed for the Deformer's life, their
  /// targets are the first targets. Throws as deform().
  Deformer(const PolygonMesh& mesh, const std::vector<Pin>& pins,
           const DeformOptions& options = {});
  ~Deformer();
  Deformer(const Deformer&) = delete;
  Deformer& operator=(const Deformer&) = delete;

  /// New targets, one per pin given to the constructor (in that order). Throws
  /// InvalidPinsError for a wrong count, a non-finite target or (planar) one off the plane.
  DeformResult solve(const std::vector<Vector3>& targets, const SolveBudget& budget = {});
  /// Continues with the current targets.
  DeformResult solve(const SolveBudget& budget = {});
  /// The validated pins (duplicates merged) with their current targets.
  const std::vector<Pin>& pins() const;
  /// Whether chord-step solves with `preview` solve the relaxed problem (SolveBudget::preview):
  /// a 3D polygon mesh under Relaxed, or under Auto with enough moving polygons.
  bool relaxesPreviews(PreviewProblem preview = PreviewProblem::Auto) const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

/// Projection onto the piecewise-Möbius shapes (paper section 9): the AMAP (or exact MC, or
/// planar IAP) deformation of `mesh` nearest to `shape` (#V by 3, same vertices), starting from
/// `shape`, every vertex a soft pin of weight `weight` towards its position in `shape` except
/// the vertices of `pins` (hard or soft, as given). A negative options.alphaInversion picks 0
/// here, so a Möbius image of the rest shape is its own projection. The soft-pin distances
/// report how far the result is from `shape`. Throws as deform, and InvalidArgumentError for a
/// shape of the wrong size, a non-finite coordinate or a weight that is not positive.
DeformResult project(const PolygonMesh& mesh, const Positions& shape, const std::vector<Pin>& pins,
                     double weight = 1.0, const DeformOptions& options = {});

}  // namespace moebius
