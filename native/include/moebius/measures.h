// Discrete conformal measures of a deformation (paper sections 4 and 5.2).
#pragma once

#include <vector>

#include "moebius/mesh.h"
#include "moebius/types.h"

namespace moebius {

/// Measures of `deformed` against the rest shape of `mesh`. Every measure is invariant to a
/// global similarity of either shape.
struct DeformationMeasures {
  /// #F quasiconformal error: ratio of the largest to the smallest singular value of the
  /// face's affine map (1 = similarity); polygons take the worst triangle of their fan.
  Vector quasiconformal;
  /// #I (interior edges, mesh.interiorFlaps() order) metric-conformal error
  /// |lcr_w / lcr_z - 1| of the flap's length cross-ratio.
  Vector metricConformal;
  /// #I intersection-angle error |phi_w - phi_z| in radians, phi the angle between the
  /// circumcircles of the two faces of the flap.
  Vector intersectionAngle;
  /// #F concyclicity of the deformed faces: 0 for triangles, else the largest
  /// |Im cr| / |cr| over the quadruples (v0, v1, v2, vm) of the face (0 = circular).
  Vector concyclicity;
  /// #F largest change of any cross-ratio (v0, v1, v2, vm) of the face, as
  /// max(| |cr_w| / |cr_z| - 1 |, |arg cr_w - arg cr_z|); 0 for triangles.
  Vector polygonCrossRatio;
  /// Faces whose orientation reversed; only for planar rest and deformed shapes, else -1.
  Index flippedFaces = -1;
};

/// Throws InvalidArgumentError when `deformed` does not have #V rows.
DeformationMeasures measureDeformation(const PolygonMesh& mesh, const Positions& deformed);

/// Largest distance between a pinned vertex of `positions` and its target.
double maxPinError(const Positions& positions, const std::vector<Pin>& pins);

/// Concyclicity (as in DeformationMeasures) of the faces of `mesh` at rest.
Vector faceConcyclicity(const PolygonMesh& mesh, const Positions& positions);

}  // namespace moebius
