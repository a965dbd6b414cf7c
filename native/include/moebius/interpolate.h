// Interpolation and extrapolation between two poses of one mesh with bounded conformal error
// (paper section 7).
//
// Extraction (once per pair): the corner reciprocals X taking M0 to M1 (2D: per face the unique
// Möbius map, signs made consistent across edges; 3D: per face the one-parameter family of maps
// taking the face to its image, the member chosen by AMAP with the positions fixed to M1), then
// the Möbius error Gamma_ik = X_{g,k} X_{f,k}^-1 of every interior edge ik between faces f, g.
// Per t: Gamma(t) = Gamma^t on the principal branch, the Möbius denominators (c_f, d_f) from the
// prescription energy under the compatibility constraints (and with exact MC the moduli
// |Gamma(t)| as hard constraints, so lcr_t / lcr_0 = (lcr_1 / lcr_0)^t), positions integrated
// from the edge vectors, and the global Möbius part applied: fit M0 -> M1 from anchor vertices
// that moved least (2D: three points; 3D: three points and the sphere through a fourth, paper
// 7.3) and take its power t in the Möbius group.
//
// Deviation from the paper, on purpose: in 3D the global map is raised to the power t in the
// Möbius group (principal matrix logarithm of the normalised quaternionic 2x2 matrix) instead of
// a linear blend with the identity, which leaves the group and so breaks the Möbius-image
// property of M(t).
#pragma once

#include <memory>
#include <vector>

#include "moebius/deform.h"
#include "moebius/mesh.h"
#include "moebius/solver.h"
#include "moebius/types.h"

namespace moebius {

/// The two poses are not related by a piecewise Möbius map (a polygon face whose cross-ratios
/// differ, a collapsed face, an edge whose Möbius error sits on the branch cut near -1).
class IncompatibleMeshesError : public InvalidMeshError {
 public:
  using InvalidMeshError::InvalidMeshError;
};

struct InterpolationOptions {
  /// Exact MC interpolation: the length cross-ratios blend geometrically and exactly.
  bool metricConformal = false;
  /// Auto: planar when both poses lie in one plane (the plane of M0), else space.
  Dimension dimension = Dimension::Auto;
  /// Iteration limit of each Gauss-Newton solve (extraction in 3D, reconstruction per t).
  int maxIterations = 200;
  /// Constraint tolerance, relative (residuals are made dimensionless).
  double tolerance = 1e-10;
};

/// One interpolated pose.
struct InterpolationResult {
  Positions positions;  ///< #V by 3 (unreferenced vertices blend linearly)
  double t = 0.0;
  bool converged = false;
  bool cancelled = false;  ///< the progress callback stopped the solve
  int iterations = 0;
  double seconds = 0.0;
  double energy = 0.0;              ///< prescription energy (normalised units)
  double maxConstraintError = 0.0;  ///< relative
};

/// Interpolates between poses M0 (the mesh's positions) and M1 (`to`, same vertices and faces).
/// Extraction happens in the constructor; at(t) then costs one reconstruction solve and reuses
/// the symbolic factorisations, so many t share one extraction.
class Interpolator {
 public:
  /// `to`: #V by 3 positions of M1. Throws InvalidArgumentError (wrong shape, non-finite values,
  /// bad options) or IncompatibleMeshesError (naming the face, edge or vertex).
  Interpolator(const PolygonMesh& from, const Positions& to,
               const InterpolationOptions& options = {});
  ~Interpolator();
  Interpolator(const Interpolator&) = delete;
  Interpolator& operator=(const Interpolator&) = delete;

  /// The pose at t (any finite t; t < 0 and t > 1 extrapolate). Not thread-safe per object.
  /// Throws InvalidArgumentError for a non-finite t.
  InterpolationResult at(double t, const ProgressCallback& progress = {});

  Dimension dimension() const;
  /// #I (mesh.interiorFlaps() order) modulus |Gamma| and angle arg(Gamma) in [0, pi] of the
  /// Möbius errors: log|Gamma| is the MC error, the angle the change of intersection angle.
  Vector errorModulus() const;
  Vector errorAngle() const;
  double extractionSeconds() const;
  /// Extraction iterations (0 in 2D, where it is closed-form).
  int extractionIterations() const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

/// What went wrong in one line (empty when converged), for the command-line tool's exit-3
/// message and Python's exceptions; `tolerance` is the one the solve was given.
std::string failureMessage(const InterpolationResult& result, double tolerance);

/// Convenience: one pose at t.
InterpolationResult interpolate(const PolygonMesh& from, const Positions& to, double t,
                                const InterpolationOptions& options = {});

}  // namespace moebius
