// Internal pieces of the interpolation shared by the planar and the space engines.
#pragma once

#include <Eigen/SparseCholesky>
#include <deque>
#include <memory>
#include <vector>

#include "moebius/interpolate.h"
#include "moebius/solver.h"

namespace moebius::detail {

/// Least-squares positions from edge vectors: minimises sum |p_k - p_i - e_ik|^2 over the mesh
/// edges, each component anchored at one vertex (which lands near the origin). The Laplacian is
/// factorised once per mesh.
class EdgeIntegrator {
 public:
  explicit EdgeIntegrator(const PolygonMesh& mesh);
  /// `edges`: #E by dimension vectors, edge e oriented as mesh.extendedEdges()[e]. Returns #V by
  /// dimension positions (unreferenced vertices at 0).
  Eigen::MatrixXd integrate(const Eigen::MatrixXd& edges) const;

 private:
  const PolygonMesh& mesh_;
  Eigen::SimplicialLDLT<SparseMatrix> laplacian_;
};

/// Edge vectors of every mesh edge averaged over the faces that hold it; `faceEdge(h)` gives the
/// vector of half-edge h (tail to head) in its own face as a row of `dimension` reals.
template <typename FaceEdge>
Eigen::MatrixXd averageEdgeVectors(const PolygonMesh& mesh, int dimension,
                                   const FaceEdge& faceEdge) {
  Eigen::MatrixXd edges = Eigen::MatrixXd::Zero(mesh.numEdges(), dimension);
  Eigen::VectorXd count = Eigen::VectorXd::Zero(mesh.numEdges());
  for (Index h = 0; h < mesh.numHalfedges(); ++h) {
    const Index e = mesh.halfedgeEdge(h);
    const double sign = mesh.extendedEdges()[e].i == mesh.tail(h) ? 1.0 : -1.0;
    edges.row(e) += sign * faceEdge(h);
    count[e] += 1.0;
  }
  for (Index e = 0; e < mesh.numEdges(); ++e) edges.row(e) /= count[e];
  return edges;
}

/// Anchor vertices of one component for the global Möbius part: the vertex that moved least,
/// then well-spread vertices among the less-moving half (2D uses the first three).
std::array<Index, 4> chooseAnchors(const PolygonMesh& mesh, Index component,
                                   const std::vector<Vector3>& from,
                                   const std::vector<Vector3>& to);

/// A closed path of half-edges: sum of sign * (edge vector of the half-edge in its face) must
/// vanish for the edge vectors to integrate.
struct PeriodCycle {
  std::vector<Index> halfedges;
  std::vector<double> signs;
  std::vector<Index> faces;  // the distinct faces of the half-edges
};

/// The cycles that closed faces do not already close: per component the 2g handle cycles
/// (tree-cotree with every boundary loop filled by a virtual face) and all boundary loops but
/// one. Empty for discs and spheres. Compatible edge vectors on a mesh with holes or handles
/// integrate only when these periods vanish.
std::vector<PeriodCycle> periodCycles(const PolygonMesh& mesh);

/// One face per component whose Möbius coefficients stay (c, d) = (0, 1) (the gauge).
std::vector<Index> gaugeFaces(const PolygonMesh& mesh);

/// Options of the constrained reconstruction solves. The prescription is a soft target: what
/// matters is the projection onto the constraints, so the energy weight falls by 10 per
/// iteration, faster than the deformation's halving (same shapes to 3 digits in
/// bench/RESULTS.md, half the iterations).
GaussNewtonOptions reconstructionOptions(const InterpolationOptions& options);

/// Per component its vertices.
std::vector<std::vector<Index>> componentVertexLists(const PolygonMesh& mesh);

/// Throws IncompatibleMeshesError when a Möbius error's angle from 1 is within kBranchMargin of
/// pi, where the principal branch of Gamma^t would jump.
void checkBranch(const Flap& flap, double angle);

/// Options of an unconstrained (energy only) Gauss-Newton solve with a constant weight.
GaussNewtonOptions leastSquaresOptions(int maxIterations);

/// A pose in normalised coordinates and the statistics of its solve.
struct PoseSolve {
  Eigen::MatrixXd positions;  // #V by dimension
  bool converged = false;
  bool cancelled = false;
  int iterations = 0;
  double energy = 0.0;
  double maxConstraintError = 0.0;
};

/// The engine of one dimension, working in normalised coordinates.
class InterpolationEngine {
 public:
  virtual ~InterpolationEngine() = default;
  virtual PoseSolve solve(double t, const ProgressCallback& progress) = 0;
  virtual Vector errorModulus() const = 0;
  virtual Vector errorAngle() const = 0;
  virtual int extractionIterations() const = 0;
  /// The reconstruction problem (energies and constraints at the last t solved), for tests.
  virtual const LeastSquaresProblem& reconstructionProblem() const = 0;
};

/// z, w: #V normalised complex positions of M0 and M1.
std::unique_ptr<InterpolationEngine> makePlanarEngine(const PolygonMesh& mesh,
                                                      std::vector<Complex> z,
                                                      std::vector<Complex> w,
                                                      const InterpolationOptions& options);
/// q, w: #V normalised positions of M0 and M1.
std::unique_ptr<InterpolationEngine> makeSpaceEngine(const PolygonMesh& mesh,
                                                     std::vector<Vector3> q, std::vector<Vector3> w,
                                                     const InterpolationOptions& options);

/// Residual blocks one per interior flap, on the nodes of its faces f and g (node = face).
template <typename FlapData>
class FlapResiduals : public ResidualSet {
 public:
  explicit FlapResiduals(const std::vector<FlapData>& flaps) : flaps_(flaps) {}
  Index numBlocks() const override { return static_cast<Index>(flaps_.size()); }
  int nodesPerBlock() const override { return 2; }
  void blockNodes(Index b, Index* nodes) const override {
    nodes[0] = flaps_[b].f;
    nodes[1] = flaps_[b].g;
  }

 protected:
  const std::vector<FlapData>& flaps_;
};

/// Breadth-first over the faces through interior edges: `flip(g)` negates face g's corner
/// reciprocals when `agreement(g, f, flap)` (their match with the face g is reached from) is
/// negative, so neighbouring faces pick the same sign (the maps are defined up to it).
template <typename Agreement, typename Flip>
void alignFaceSigns(const PolygonMesh& mesh, const Agreement& agreement, const Flip& flip) {
  const Index F = mesh.numFaces();
  std::vector<std::vector<std::pair<Index, const Flap*>>> neighbours(F);
  for (const Flap& flap : mesh.interiorFlaps()) {
    neighbours[flap.f].emplace_back(flap.g, &flap);
    neighbours[flap.g].emplace_back(flap.f, &flap);
  }
  std::vector<char> seen(F, 0);
  for (Index seed = 0; seed < F; ++seed) {
    if (seen[seed]) continue;
    seen[seed] = 1;
    std::deque<Index> queue{seed};
    while (!queue.empty()) {
      const Index f = queue.front();
      queue.pop_front();
      for (const auto& [g, flap] : neighbours[f]) {
        if (seen[g]) continue;
        seen[g] = 1;
        if (agreement(g, f, *flap) < 0.0) flip(g);
        queue.push_back(g);
      }
    }
  }
}

/// Names an interior flap in messages: "edge (i, k) between faces f and g".
std::string describeFlap(const Flap& flap);

/// Largest angle of a Möbius error from 1 that still interpolates unambiguously: beyond it
/// Gamma is within 0.1 rad of -1, where the principal branch of Gamma^t would jump.
constexpr double kBranchMargin = 0.1;

}  // namespace moebius::detail
