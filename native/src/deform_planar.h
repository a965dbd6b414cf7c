// The planar (complex) ED system of the deformation, internal to the library.
#pragma once

#include <vector>

#include "moebius/deform.h"
#include "moebius/solver.h"

namespace moebius::detail {

/// Solves the planar problem: z are the rest positions and `pinned` the targets of the pinned
/// vertices (both normalised, #V complex), `isPinned` marks pins. Returns the deformed positions.
struct PlanarSolve {
  std::vector<Complex> positions;
  SolveReport amap;
  SolveReport exact;  ///< the MC or IAP stage (empty for AMAP)
  bool converged = false;
  bool cancelled = false;
};

/// The planar least-squares problem: AMAP (+ inversion) energies, polygon cross-ratio
/// constraints and, with `exactMode` MC or IAP, edge deviations e with their constraints.
/// Pinned w and unused vertices are fixed nodes.
LeastSquaresProblem makePlanarProblem(const PolygonMesh& mesh, const std::vector<Complex>& z,
                                      const std::vector<char>& isPinned, DeformMode exactMode,
                                      double alphaInversion);

PlanarSolve solvePlanar(const PolygonMesh& mesh, const std::vector<Complex>& z,
                        const std::vector<Complex>& targets, const std::vector<char>& isPinned,
                        const DeformOptions& options, double alphaInversion);

}  // namespace moebius::detail
