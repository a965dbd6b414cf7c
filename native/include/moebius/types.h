// Eigen aliases and the typed errors used across the moebius library.
#pragma once

#include <Eigen/Core>
#include <Eigen/SparseCore>
#include <complex>
#include <limits>
#include <stdexcept>
#include <string>
#include <vector>

namespace moebius {

using Index = Eigen::Index;
using Complex = std::complex<double>;

using Vector = Eigen::VectorXd;
using Vector2 = Eigen::Vector2d;
using Vector3 = Eigen::Vector3d;
using Vector4 = Eigen::Vector4d;
using IndexVector = Eigen::Matrix<Index, Eigen::Dynamic, 1>;
/// #V by 3 vertex positions, row-major so numpy arrays map without a copy.
using Positions = Eigen::Matrix<double, Eigen::Dynamic, 3, Eigen::RowMajor>;
using SparseMatrix = Eigen::SparseMatrix<double, Eigen::ColMajor, int>;

/// Polygon faces in compressed form: face f has the vertices
/// indices[offsets[f]] .. indices[offsets[f + 1] - 1], counter-clockwise.
struct PolygonList {
  std::vector<Index> offsets{0};
  std::vector<Index> indices;

  Index size() const { return static_cast<Index>(offsets.size()) - 1; }
  Index degree(Index f) const { return offsets[f + 1] - offsets[f]; }
  Index vertex(Index f, Index corner) const { return indices[offsets[f] + corner]; }
  void add(const std::vector<Index>& polygon) {
    indices.insert(indices.end(), polygon.begin(), polygon.end());
    offsets.push_back(static_cast<Index>(indices.size()));
  }
};

/// Weight of a hard pin: the vertex reaches its target exactly.
inline constexpr double kHardPin = std::numeric_limits<double>::infinity();

/// One pinned vertex and its target position. A finite positive weight makes the pin soft: a
/// least-squares pull W * (area share of the vertex) * |w - target|^2 against the AMAP energy,
/// so a region of given area and weight pulls the same on any mesh resolution or size.
struct Pin {
  Index vertex;
  Vector3 target;
  double weight = kHardPin;
  bool hard() const { return weight == kHardPin; }
};

/// Base of every error the library reports for bad input or a failed solve.
class Error : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

/// The mesh is unusable as given (the message names the face, edge or vertex).
class InvalidMeshError : public Error {
 public:
  using Error::Error;
};

/// A pin is unusable (the message names the pin and vertex).
class InvalidPinsError : public Error {
 public:
  using Error::Error;
};

/// An argument or option is out of its range.
class InvalidArgumentError : public Error {
 public:
  using Error::Error;
};

/// A file could not be read or parsed (the message names the file and line).
class ParseError : public Error {
 public:
  using Error::Error;
};

/// The requested feature does not exist yet for this input.
class UnsupportedError : public Error {
 public:
  using Error::Error;
};

}  // namespace moebius
