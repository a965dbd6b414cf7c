// libFuzzer target: parseObj on any bytes, then mesh validation of whatever parsed.
// Properties: only ParseError (naming the file and an existing line) or InvalidMeshError
// escape; a parsed mesh has in-range indices and texture corners laid out like its faces.
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <string>

#include "fuzz_support.h"
#include "moebius/io.h"
#include "moebius/mesh.h"

namespace {

void checkParsedMesh(const moebius::ObjMesh& mesh) {
  using moebius::fuzz::fail;
  if (!mesh.positions.allFinite()) fail("a parsed position is not finite");
  if (!mesh.texcoords.allFinite()) fail("a parsed texture coordinate is not finite");
  for (const moebius::Index vertex : mesh.faces.indices) {
    if (vertex < 0 || vertex >= mesh.positions.rows()) fail("face index out of range");
  }
  if (!mesh.faceTexcoords.indices.empty()) {
    if (mesh.faceTexcoords.offsets != mesh.faces.offsets) fail("texture corners off the faces");
    for (const moebius::Index texcoord : mesh.faceTexcoords.indices) {
      if (texcoord < 0 || texcoord >= mesh.texcoords.rows()) fail("vt index out of range");
    }
  }
  for (moebius::Index f = 0; f < mesh.faces.size(); ++f) {
    if (mesh.faces.degree(f) < 3) fail("parsed face with fewer than 3 corners");
  }
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  const std::string text(reinterpret_cast<const char*>(data), size);
  const std::string name = "fuzz.obj";
  moebius::ObjMesh mesh;
  try {
    mesh = moebius::parseObj(text, name);
  } catch (const moebius::ParseError& error) {
    moebius::fuzz::checkParseErrorMessage(error.what(), name, text);
    return 0;
  }
  checkParsedMesh(mesh);
  try {
    const moebius::PolygonMesh polygonMesh(mesh.positions, mesh.faces);
    if (polygonMesh.numFaces() != mesh.faces.size()) moebius::fuzz::fail("faces lost");
  } catch (const moebius::InvalidMeshError&) {
    // A parsed file may still be no valid mesh; the error names the face, edge or vertex.
  }
  return 0;
}
