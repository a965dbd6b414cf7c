// OBJ and pin-file reading and writing.
#pragma once

#include <string>
#include <vector>

#include "moebius/types.h"

namespace moebius {

/// An OBJ mesh with what must survive a round trip: vertex order, polygon faces and
/// texture coordinates (faces written as `f v/vt`).
struct ObjMesh {
  Positions positions;                                                  ///< #V by 3
  PolygonList faces;                                                    ///< vertex indices, 0-based
  Eigen::Matrix<double, Eigen::Dynamic, 2, Eigen::RowMajor> texcoords;  ///< #T by 2
  PolygonList faceTexcoords;  ///< same layout as faces, or empty when the file has none
};

/// Reads a Wavefront OBJ (v, vt, f with negative and slashed indices; vn, groups, materials and
/// other lines are ignored: normals of a deformed shape would be stale).
/// Throws ParseError "FILE:LINE: what is wrong" on any malformed input; never crashes.
ObjMesh readObj(const std::string& path);
ObjMesh parseObj(const std::string& text, const std::string& name = "<string>");

/// Writes `positions` (#V by 3) with the faces and texture coordinates of `mesh`.
/// Writes to a temporary file and renames it, so a failure leaves no partial file.
void writeObj(const std::string& path, const ObjMesh& mesh, const Positions& positions);

/// Reads a pin file: `index x y z [weight]` a line (weight: positive, or `hard`, the default),
/// blank lines and `#` lines skipped.
/// Throws ParseError "FILE:LINE: what is wrong".
std::vector<Pin> readPins(const std::string& path);
std::vector<Pin> parsePins(const std::string& text, const std::string& name = "<string>");

}  // namespace moebius
