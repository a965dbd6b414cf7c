// libFuzzer target: bytes decoded into a small mesh and pins, then mesh validation and, when the
// mesh is valid, a short deform() (at most 3 iterations) in 2D or 3D and the measures of its
// result.
// Properties: only moebius::Error subclasses escape; the result has a row per vertex, leaves
// unreferenced vertices bitwise where they were, and when converged is finite with every hard
// pin on its target.
//
// Byte layout (read front to back, missing bytes are 0; fuzz/make_corpus.py writes seeds):
//   options: mode (% 4: amap, mc, iap, amap), dimension (% 4: auto, 2D, 3D, auto), system (% 4:
//            auto, cv, ed, auto), flags (bit 0: every z is 0, bit 1: region of 1 ring),
//            max iterations (1 + b % 3)
//   vertices: count 3 + b % 14, then x y z each a byte: a signed byte / 8, or 0x80 followed by
//            8 bytes of a raw double (huge, tiny, non-finite)
//   faces: count 1 + b % 16, each: degree 3 + max(0, b % 8 - 5), then its vertex indices
//   pins: count b % 6, each: vertex index, target offset (3 signed bytes / 32), weight byte
//   indices: b % #V, except 0xFF (-1) and 0xFE (#V), which must be rejected
//   weights: < 128 hard, 128..250 soft (b - 127) / 8, 251 zero, 252 -1, 253 NaN, 254 inf, 255 1e300
#include <algorithm>
#include <array>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <limits>
#include <string>
#include <vector>

#include "fuzz_support.h"
#include "moebius/deform.h"
#include "moebius/measures.h"
#include "moebius/mesh.h"

namespace {

using moebius::Index;

/// Front-to-back reader that yields zeros once the input is used up.
class ByteReader {
 public:
  ByteReader(const std::uint8_t* data, std::size_t size) : data_(data), size_(size) {}

  std::uint8_t byte() { return position_ < size_ ? data_[position_++] : 0; }

  double coordinate() {
    const std::uint8_t first = byte();
    if (first != 0x80) return static_cast<std::int8_t>(first) / 8.0;
    std::uint8_t raw[sizeof(double)];
    for (std::uint8_t& b : raw) b = byte();
    double value;
    std::memcpy(&value, raw, sizeof value);
    return value;
  }

  Index index(Index count) {
    const std::uint8_t b = byte();
    if (b == 0xFF) return -1;
    if (b == 0xFE) return count;
    return b % count;
  }

  double weight() {
    const std::uint8_t b = byte();
    if (b < 128) return moebius::kHardPin;
    if (b <= 250) return (b - 127) / 8.0;
    switch (b) {
      case 251:
        return 0.0;
      case 252:
        return -1.0;
      case 253:
        return std::numeric_limits<double>::quiet_NaN();
      case 254:
        return std::numeric_limits<double>::infinity();
      default:
        return 1e300;
    }
  }

 private:
  const std::uint8_t* data_;
  std::size_t size_;
  std::size_t position_ = 0;
};

void checkResult(const moebius::PolygonMesh& mesh, const std::vector<moebius::Pin>& pins,
                 const moebius::DeformResult& result) {
  using moebius::fuzz::fail;
  if (result.positions.rows() != mesh.numVertices()) fail("result has the wrong vertex count");
  for (Index v = 0; v < mesh.numVertices(); ++v) {
    if (!mesh.isReferenced(v) && result.positions.row(v) != mesh.positions().row(v)) {
      fail("unreferenced vertex " + std::to_string(v) + " moved");
    }
  }
  if (!result.converged) return;
  if (!result.positions.allFinite()) fail("converged result is not finite");
  double size = mesh.boundingBoxDiagonal();
  for (const moebius::Pin& pin : pins) size = std::max(size, pin.target.norm());
  for (const moebius::Pin& pin : pins) {
    const double error = (result.positions.row(pin.vertex).transpose() - pin.target).norm();
    if (pin.hard() && !(error <= 1e-6 * size)) {
      fail("hard pin at vertex " + std::to_string(pin.vertex) + " is " + std::to_string(error) +
           " off its target");
    }
  }
}

void printInput(const moebius::Positions& positions, const moebius::PolygonList& faces,
                const std::vector<moebius::Pin>& pins, const moebius::DeformOptions& options) {
  std::fprintf(stderr, "mode %d dimension %d system %d region rings %d max iterations %d\n",
               static_cast<int>(options.mode), static_cast<int>(options.dimension),
               static_cast<int>(options.system), options.regionRings, options.maxIterations);
  for (Index v = 0; v < positions.rows(); ++v) {
    std::fprintf(stderr, "v %.17g %.17g %.17g\n", positions(v, 0), positions(v, 1),
                 positions(v, 2));
  }
  for (Index f = 0; f < faces.size(); ++f) {
    std::fprintf(stderr, "f");
    for (Index c = 0; c < faces.degree(f); ++c) {
      std::fprintf(stderr, " %lld", static_cast<long long>(faces.vertex(f, c)));
    }
    std::fprintf(stderr, "\n");
  }
  for (const moebius::Pin& pin : pins) {
    std::fprintf(stderr, "pin %lld %.17g %.17g %.17g %g\n", static_cast<long long>(pin.vertex),
                 pin.target.x(), pin.target.y(), pin.target.z(), pin.weight);
  }
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  ByteReader input(data, size);
  moebius::DeformOptions options;
  options.mode = std::array{moebius::DeformMode::Amap, moebius::DeformMode::MetricConformal,
                            moebius::DeformMode::IntersectionAngle,
                            moebius::DeformMode::Amap}[input.byte() % 4];
  options.dimension =
      std::array{moebius::Dimension::Auto, moebius::Dimension::Planar, moebius::Dimension::Space,
                 moebius::Dimension::Auto}[input.byte() % 4];
  options.system =
      std::array{moebius::SpaceSystem::Auto, moebius::SpaceSystem::CornerVariables,
                 moebius::SpaceSystem::EdgeDeviation, moebius::SpaceSystem::Auto}[input.byte() % 4];
  const std::uint8_t flags = input.byte();
  const bool flat = (flags & 1) != 0;
  if ((flags & 2) != 0) options.regionRings = 1;
  options.maxIterations = 1 + input.byte() % 3;

  const Index numVertices = 3 + input.byte() % 14;
  moebius::Positions positions(numVertices, 3);
  for (Index v = 0; v < numVertices; ++v) {
    for (int axis = 0; axis < 3; ++axis) positions(v, axis) = input.coordinate();
    if (flat) positions(v, 2) = 0.0;
  }
  moebius::PolygonList faces;
  const int numFaces = 1 + input.byte() % 16;
  std::vector<Index> face;
  for (int f = 0; f < numFaces; ++f) {
    const int degree = 3 + std::max(0, input.byte() % 8 - 5);
    face.clear();
    for (int corner = 0; corner < degree; ++corner) face.push_back(input.index(numVertices));
    faces.add(face);
  }
  std::vector<moebius::Pin> pins;
  const int numPins = input.byte() % 6;
  for (int p = 0; p < numPins; ++p) {
    moebius::Pin pin{input.index(numVertices), moebius::Vector3::Zero()};
    for (int axis = 0; axis < 3; ++axis) {
      pin.target[axis] = static_cast<std::int8_t>(input.byte()) / 32.0;
    }
    if (flat) pin.target.z() = 0.0;
    if (pin.vertex >= 0 && pin.vertex < numVertices) {
      pin.target += positions.row(pin.vertex).transpose();
    }
    pin.weight = input.weight();
    pins.push_back(pin);
  }

  // MOEBIUS_FUZZ_VERBOSE=1 prints each decoded input and its outcome, to see what a corpus reaches.
  static const bool verbose = std::getenv("MOEBIUS_FUZZ_VERBOSE") != nullptr;
  if (verbose) printInput(positions, faces, pins, options);
  try {
    const moebius::PolygonMesh mesh(positions, faces);
    const moebius::DeformResult result = moebius::deform(mesh, pins, options);
    checkResult(mesh, moebius::validatePins(mesh, pins), result);
    // The measures take any shape of the mesh (moebius measure reads it from a file).
    if (result.positions.allFinite()) moebius::measureDeformation(mesh, result.positions);
    if (verbose) {
      std::fprintf(stderr, "solved %s: %d iterations, converged %d, constraint error %g\n",
                   result.dimension == moebius::Dimension::Planar ? "2D" : "3D", result.iterations,
                   result.converged ? 1 : 0, result.maxConstraintError);
    }
  } catch (const moebius::Error& error) {
    // Typed errors (invalid mesh, pins or arguments, unsupported input) are the expected outcome.
    if (verbose) std::fprintf(stderr, "error: %s\n", error.what());
  }
  return 0;
}
