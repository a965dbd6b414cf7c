// Space interpolation (paper 7.1-7.3 with quaternions).
#include <Eigen/Geometry>
#include <algorithm>
#include <cmath>
#include <deque>

#include "interpolate_internal.h"
#include "mobius_maps.h"
#include "moebius/algebra.h"
#include "residual_blocks.h"

namespace moebius::detail {
namespace {

// ---- Extraction: per face the family m_f o R_f(theta) of maps taking it to its image ----

// Corner reciprocal of a face corner on the family: (cos theta/2 + m sin theta/2) X, where R_f
// rotates about the face's rest circle and m is its rotation axis seen from that corner.
struct FamilyCorner {
  Quaternion base;  // X of m_f at the corner
  Vector3 axis;     // unit axis m
  Quaternion at(double theta) const {
    const double c = std::cos(0.5 * theta), s = std::sin(0.5 * theta);
    return Quaternion(c, s * axis.x(), s * axis.y(), s * axis.z()) * base;
  }
  Quaternion derivative(double theta) const {
    const double c = std::cos(0.5 * theta), s = std::sin(0.5 * theta);
    return Quaternion(-0.5 * s, 0.5 * c * axis.x(), 0.5 * c * axis.y(), 0.5 * c * axis.z()) * base;
  }
};

struct CornerPair {
  Index f, g;    // faces (theta nodes)
  Index cf, cg;  // corners (half-edges)
};

// AMAP with the positions fixed to M1: X_{g,v}(theta_g) - X_{f,v}(theta_f) at shared vertices.
class FamilyDifferences final : public ResidualSet {
 public:
  FamilyDifferences(const std::vector<CornerPair>& pairs, const std::vector<FamilyCorner>& corners)
      : pairs_(pairs), corners_(corners) {}
  Index numBlocks() const override { return static_cast<Index>(pairs_.size()); }
  int residualsPerBlock() const override { return 4; }
  int nodesPerBlock() const override { return 2; }
  void blockNodes(Index b, Index* nodes) const override {
    nodes[0] = pairs_[b].f;
    nodes[1] = pairs_[b].g;
  }
  void evaluate(Index b, const Vector& x, double* residual, double* jacobian) const override {
    const CornerPair& p = pairs_[b];
    const FamilyCorner& cf = corners_[p.cf];
    const FamilyCorner& cg = corners_[p.cg];
    putQuaternion(residual, cg.at(x[p.g]) - cf.at(x[p.f]));
    if (!jacobian) return;
    const Vector4 df = cf.derivative(x[p.f]).coeffs(), dg = cg.derivative(x[p.g]).coeffs();
    for (int r = 0; r < 4; ++r) {
      jacobian[r * 2] = -df[r];
      jacobian[r * 2 + 1] = dg[r];
    }
  }

 private:
  const std::vector<CornerPair>& pairs_;
  const std::vector<FamilyCorner>& corners_;
};

// ---- Reconstruction: Möbius denominators (c_f, d_f), 8 reals per face ----

inline Quaternion denominator(const Vector& x, Index f, const Quaternion& q) {
  return quaternionAt(x, 8 * f) * q + quaternionAt(x, 8 * f + 4);
}

// Each face's denominator is written in the face's own frame, D_f(q) = c (q - centre_f) / size_f
// + d, the same maps as c q + d but with c and d of one scale on any mesh resolution (the
// global form makes the normal matrix too ill-conditioned to factorise on fine meshes).
struct FaceFrames {
  std::vector<Vector3> centre;
  std::vector<double> inverseSize;
  Quaternion local(Index f, const Vector3& p) const {
    return Quaternion::imaginary((p - centre[f]) * inverseSize[f]);
  }
};

struct SpaceFlap {
  Index f, g;
  Quaternion fi, fk, gi, gk;  // q_i and q_k in the frames of f and g
  Quaternion qik;             // q_k - q_i
  Quaternion unitInverse;     // |q_ik| q_ik^-1
};

// Prescription per interior edge: D_g(q_k) Gamma - D_f(q_k) and D_f(q_i) P - D_g(q_i) with
// P = q_ik^-1 conj(Gamma) q_ik (Gamma = X_{g,k} X_{f,k}^-1 = q_ik^-1 conj(...) from eq. 7).
class SpacePrescription final : public FlapResiduals<SpaceFlap> {
 public:
  SpacePrescription(const std::vector<SpaceFlap>& flaps, const std::vector<Quaternion>& gamma,
                    const std::vector<Quaternion>& conjugated)
      : FlapResiduals(flaps), gamma_(gamma), conjugated_(conjugated) {}
  int residualsPerBlock() const override { return 8; }
  void evaluate(Index b, const Vector& x, double* residual, double* jacobian) const override {
    const SpaceFlap& p = flaps_[b];
    const Quaternion& G = gamma_[b];
    const Quaternion& P = conjugated_[b];
    putQuaternion(residual, denominator(x, p.g, p.gk) * G - denominator(x, p.f, p.fk));
    putQuaternion(residual + 4, denominator(x, p.f, p.fi) * P - denominator(x, p.g, p.gi));
    if (!jacobian) return;
    const Eigen::Matrix4d I = Eigen::Matrix4d::Identity();
    putBlock(jacobian, 16, 0, 0, -p.fk.rightMatrix());
    putBlock(jacobian, 16, 0, 4, -I);
    putBlock(jacobian, 16, 0, 8, (p.gk * G).rightMatrix());
    putBlock(jacobian, 16, 0, 12, G.rightMatrix());
    putBlock(jacobian, 16, 4, 0, (p.fi * P).rightMatrix());
    putBlock(jacobian, 16, 4, 4, P.rightMatrix());
    putBlock(jacobian, 16, 4, 8, -p.gi.rightMatrix());
    putBlock(jacobian, 16, 4, 12, -I);
  }

 private:
  const std::vector<Quaternion>& gamma_;
  const std::vector<Quaternion>& conjugated_;
};

// Compatibility, reciprocal form of eq. 7: D_f(q_k) Q conj(D_f(q_i)) - D_g(q_k) Q conj(D_g(q_i))
// with Q = |q_ik| q_ik^-1 (dimensionless).
class SpaceCompatibility final : public FlapResiduals<SpaceFlap> {
 public:
  using FlapResiduals::FlapResiduals;
  int residualsPerBlock() const override { return 4; }
  void evaluate(Index b, const Vector& x, double* residual, double* jacobian) const override {
    const SpaceFlap& p = flaps_[b];
    const Quaternion& Q = p.unitInverse;
    const Quaternion fk = denominator(x, p.f, p.fk), fi = denominator(x, p.f, p.fi);
    const Quaternion gk = denominator(x, p.g, p.gk), gi = denominator(x, p.g, p.gi);
    putQuaternion(residual, fk * Q * fi.conj() - gk * Q * gi.conj());
    if (!jacobian) return;
    const Eigen::Matrix4d C = conjugationMatrix();
    auto put = [&](int column, const Quaternion& Dk, const Quaternion& Di, const Quaternion& qk,
                   const Quaternion& qi, double sign) {
      const Eigen::Matrix4d dc =
          (qk * Q * Di.conj()).rightMatrix() + (Dk * Q * qi.conj()).leftMatrix() * C;
      const Eigen::Matrix4d dd = (Q * Di.conj()).rightMatrix() + (Dk * Q).leftMatrix() * C;
      putBlock(jacobian, 16, 0, column, sign * dc);
      putBlock(jacobian, 16, 0, column + 4, sign * dd);
    };
    put(0, fk, fi, p.fk, p.fi, 1.0);
    put(8, gk, gi, p.gk, p.gi, -1.0);
  }
};

// Imaginary-preserving faces: Re(c_f conj(d_f)) = 0.
class SpaceImaginaryPreserving final : public ResidualSet {
 public:
  explicit SpaceImaginaryPreserving(std::vector<Index> faces) : faces_(std::move(faces)) {}
  Index numBlocks() const override { return static_cast<Index>(faces_.size()); }
  int residualsPerBlock() const override { return 1; }
  int nodesPerBlock() const override { return 1; }
  void blockNodes(Index b, Index* nodes) const override { nodes[0] = faces_[b]; }
  void evaluate(Index b, const Vector& x, double* residual, double* jacobian) const override {
    const Index f = faces_[b];
    const Vector4 c = quaternionAt(x, 8 * f).coeffs(), d = quaternionAt(x, 8 * f + 4).coeffs();
    residual[0] = c.dot(d);
    if (!jacobian) return;
    for (int n = 0; n < 4; ++n) {
      jacobian[n] = d[n];
      jacobian[4 + n] = c[n];
    }
  }

 private:
  std::vector<Index> faces_;
};

// Exact MC: |D_f(q_k)|^2 - |Gamma|^2 |D_g(q_k)|^2 and |D_g(q_i)|^2 - |Gamma|^2 |D_f(q_i)|^2.
class SpaceModulus final : public FlapResiduals<SpaceFlap> {
 public:
  SpaceModulus(const std::vector<SpaceFlap>& flaps, const std::vector<Quaternion>& gamma)
      : FlapResiduals(flaps), gamma_(gamma) {}
  int residualsPerBlock() const override { return 2; }
  void evaluate(Index b, const Vector& x, double* residual, double* jacobian) const override {
    const SpaceFlap& p = flaps_[b];
    const double g2 = gamma_[b].squaredNorm();
    const Quaternion fk = denominator(x, p.f, p.fk), gk = denominator(x, p.g, p.gk);
    const Quaternion fi = denominator(x, p.f, p.fi), gi = denominator(x, p.g, p.gi);
    residual[0] = fk.squaredNorm() - g2 * gk.squaredNorm();
    residual[1] = gi.squaredNorm() - g2 * fi.squaredNorm();
    if (!jacobian) return;
    auto put = [&](int row, int column, const Quaternion& D, const Quaternion& q, double factor) {
      const Eigen::RowVector4d dc = 2.0 * factor * D.coeffs().transpose() * q.rightMatrix();
      const Eigen::RowVector4d dd = 2.0 * factor * D.coeffs().transpose();
      putBlock(jacobian, 16, row, column, dc);
      putBlock(jacobian, 16, row, column + 4, dd);
    };
    put(0, 0, fk, p.fk, 1.0);
    put(0, 8, gk, p.gk, -g2);
    put(1, 0, fi, p.fi, -g2);
    put(1, 8, gi, p.gi, 1.0);
  }

 private:
  const std::vector<Quaternion>& gamma_;
};

// A period: the edge vectors conj(X_a) q_ab X_b (X = D_f^-1) along one cycle sum to zero.
class SpacePeriod final : public ResidualSet {
 public:
  SpacePeriod(const PolygonMesh& mesh, PeriodCycle cycle, const std::vector<Vector3>& q,
              const FaceFrames& frames)
      : mesh_(mesh), cycle_(std::move(cycle)), q_(q), frames_(frames) {}
  Index numBlocks() const override { return 1; }
  int residualsPerBlock() const override { return 3; }
  int nodesPerBlock() const override { return static_cast<int>(cycle_.faces.size()); }
  void blockNodes(Index, Index* nodes) const override {
    std::copy(cycle_.faces.begin(), cycle_.faces.end(), nodes);
  }
  void evaluate(Index, const Vector& x, double* residual, double* jacobian) const override {
    const int K = 8 * nodesPerBlock();
    if (jacobian) std::fill(jacobian, jacobian + 3 * K, 0.0);
    Vector3 sum = Vector3::Zero();
    const Eigen::Matrix4d C = conjugationMatrix();
    for (size_t n = 0; n < cycle_.halfedges.size(); ++n) {
      const Index h = cycle_.halfedges[n];
      const Index f = mesh_.halfedgeFace(h);
      const double sign = cycle_.signs[n];
      const Quaternion qa = frames_.local(f, q_[mesh_.tail(h)]);
      const Quaternion qb = frames_.local(f, q_[mesh_.head(h)]);
      const Quaternion qab = Quaternion::imaginary(q_[mesh_.head(h)] - q_[mesh_.tail(h)]);
      const Quaternion Xa = denominator(x, f, qa).inverse(), Xb = denominator(x, f, qb).inverse();
      sum += sign * (Xa.conj() * qab * Xb).vec();
      if (!jacobian) continue;
      const int column =
          8 * static_cast<int>(std::lower_bound(cycle_.faces.begin(), cycle_.faces.end(), f) -
                               cycle_.faces.begin());
      // dX = -X dD X and dD = dc q + dd.
      const Eigen::Matrix4d dXa = -Xa.leftMatrix() * Xa.rightMatrix();
      const Eigen::Matrix4d dXb = -Xb.leftMatrix() * Xb.rightMatrix();
      const Eigen::Matrix4d viaA = (qab * Xb).rightMatrix() * C * dXa;
      const Eigen::Matrix4d viaB = (Xa.conj() * qab).leftMatrix() * dXb;
      const Eigen::Matrix4d dc = viaA * qa.rightMatrix() + viaB * qb.rightMatrix();
      const Eigen::Matrix4d dd = viaA + viaB;
      for (int r = 0; r < 3; ++r) {
        for (int c = 0; c < 4; ++c) {
          jacobian[r * K + column + c] += sign * dc(r + 1, c);
          jacobian[r * K + column + 4 + c] += sign * dd(r + 1, c);
        }
      }
    }
    residual[0] = sum.x();
    residual[1] = sum.y();
    residual[2] = sum.z();
  }

 private:
  const PolygonMesh& mesh_;
  PeriodCycle cycle_;
  const std::vector<Vector3>& q_;
  const FaceFrames& frames_;
};

Quaternion fromEigen(const Eigen::Quaterniond& q) { return {q.w(), q.x(), q.y(), q.z()}; }

Index cornerOf(const PolygonMesh& mesh, Index f, Index v) {
  const Index first = mesh.faces().offsets[f];
  for (Index c = 0; c < mesh.faceDegree(f); ++c) {
    if (mesh.faceVertex(f, c) == v) return first + c;
  }
  return -1;
}

// Distance of p from the circle through a, b, c (infinite when they are collinear).
double circleDistance(const Vector3& a, const Vector3& b, const Vector3& c, const Vector3& p) {
  const Vector3 u = b - a, v = c - a, n = u.cross(v);
  if (!(n.squaredNorm() > 0.0)) return std::numeric_limits<double>::infinity();
  const Vector3 centre =
      a + (v.squaredNorm() * n.cross(u) + u.squaredNorm() * v.cross(n)) / (2.0 * n.squaredNorm());
  const Vector3 normal = n.normalized();
  const Vector3 d = p - centre;
  const double height = d.dot(normal);
  const double planar = (d - height * normal).norm() - (a - centre).norm();
  return std::sqrt(height * height + planar * planar);
}

class SpaceEngine final : public InterpolationEngine {
 public:
  SpaceEngine(const PolygonMesh& mesh, std::vector<Vector3> q, std::vector<Vector3> w,
              const InterpolationOptions& options)
      : mesh_(mesh), q_(std::move(q)), w_(std::move(w)), options_(options), integrator_(mesh) {
    extract();
    buildProblems();
    fitGlobal();
  }

  PoseSolve solve(double t, const ProgressCallback& progress) override {
    for (size_t e = 0; e < gamma_.size(); ++e) {
      gammaT_[e] = quaternionPower(gamma_[e], t);
      const SpaceFlap& p = flaps_[e];
      conjugatedT_[e] = p.qik.inverse() * gammaT_[e].conj() * p.qik;
    }
    Vector x = identity_;
    leastSquares_->solve(x);
    const SolveReport report = constrained_->solve(x, progress);

    const Eigen::MatrixXd edges = averageEdgeVectors(mesh_, 3, [&](Index h) {
      const Index f = mesh_.halfedgeFace(h);
      const Index a = mesh_.tail(h), b = mesh_.head(h);
      const Quaternion Xa = denominator(x, f, frames_.local(f, q_[a])).inverse();
      const Quaternion Xb = denominator(x, f, frames_.local(f, q_[b])).inverse();
      const Vector3 e = (Xa.conj() * Quaternion::imaginary(q_[b] - q_[a]) * Xb).vec();
      return Eigen::RowVector3d(e.transpose());
    });
    const Eigen::MatrixXd integrated = integrator_.integrate(edges);

    PoseSolve pose;
    pose.positions = Eigen::MatrixXd::Zero(mesh_.numVertices(), 3);
    bool placed = true;
    for (Index c = 0; c < mesh_.numComponents(); ++c) {
      std::array<Vector3, 4> current, rest;
      for (int n = 0; n < 4; ++n) {
        current[n] = integrated.row(anchors_[c][n]).transpose();
        rest[n] = q_[anchors_[c][n]];
      }
      const std::optional<SpaceMobius> back = fitAnchors(current, rest, virtualFourth_[c]);
      if (!back) {
        placed = false;
        continue;
      }
      const SpaceMobius map = spacePower(logGlobal_[c], t) * *back;
      for (Index v : componentVertices_[c]) {
        pose.positions.row(v) = map.apply(integrated.row(v).transpose()).transpose();
      }
    }
    pose.converged = report.converged && placed && pose.positions.allFinite();
    pose.cancelled = report.cancelled;
    pose.iterations = report.iterations;
    pose.energy = report.energy;
    pose.maxConstraintError = report.maxConstraintError;
    return pose;
  }

  Vector errorModulus() const override {
    Vector m(gamma_.size());
    for (size_t e = 0; e < gamma_.size(); ++e) m[e] = gamma_[e].norm();
    return m;
  }
  Vector errorAngle() const override {
    Vector a(gamma_.size());
    for (size_t e = 0; e < gamma_.size(); ++e) a[e] = quaternionAngle(gamma_[e]);
    return a;
  }
  const LeastSquaresProblem& reconstructionProblem() const override { return full_; }
  int extractionIterations() const override { return extractionIterations_; }

 private:
  // The map of face f taking it to its image with the face's plane sent to its image's plane
  // (rotation of the normals, then a complex Möbius map in the image plane), or for a
  // non-planar image the unique map through a fourth vertex; corners at every face vertex.
  void initialFace(Index f, std::vector<FamilyCorner>& corners, bool& free) {
    const Index degree = mesh_.faceDegree(f);
    const Index first = mesh_.faces().offsets[f];
    const std::array<Index, 3> picks{0, degree / 3, (2 * degree) / 3};
    std::array<Index, 3> v;
    for (int n = 0; n < 3; ++n) v[n] = mesh_.faceVertex(f, picks[n]);
    const Vector3 n0 = (q_[v[1]] - q_[v[0]]).cross(q_[v[2]] - q_[v[0]]);
    const Vector3 n1 = (w_[v[1]] - w_[v[0]]).cross(w_[v[2]] - w_[v[0]]);
    double size = 0.0, restSize = 0.0;
    for (Index c = 0; c < degree; ++c) {
      size = std::max(size, (w_[mesh_.faceVertex(f, c)] - w_[v[0]]).norm());
      restSize = std::max(restSize, (q_[mesh_.faceVertex(f, c)] - q_[v[0]]).norm());
    }
    if (!(n1.norm() > 1e-14 * size * size) || !(n0.norm() > 1e-14 * restSize * restSize)) {
      throw IncompatibleMeshesError("face " + std::to_string(f) +
                                    " collapses to a line or a point in one of the poses, so no "
                                    "Möbius map takes it to the other");
    }
    const Vector3 normal0 = n0.normalized(), normal1 = n1.normalized();
    // The rest face is concyclic when every vertex lies on the circle of the three picks.
    bool concyclic = true;
    for (Index c = 0; c < degree; ++c) {
      const Vector3& p = q_[mesh_.faceVertex(f, c)];
      if (circleDistance(q_[v[0]], q_[v[1]], q_[v[2]], p) > kConcyclicTolerance * restSize) {
        concyclic = false;
      }
    }
    free = concyclic;

    const Eigen::Quaterniond turn = Eigen::Quaterniond::FromTwoVectors(normal0, normal1);
    const Quaternion rho = fromEigen(turn).conj();  // conj(rho) q rho = turn q
    const Vector3 e1 = (w_[v[1]] - w_[v[0]]).normalized();
    const Vector3 e2 = normal1.cross(e1);
    auto inPlane = [&](const Vector3& d) { return Complex(d.dot(e1), d.dot(e2)); };
    std::array<Complex, 3> from, to;
    for (int n = 0; n < 3; ++n) {
      from[n] = inPlane(turn * (q_[v[n]] - q_[v[0]]));
      to[n] = inPlane(w_[v[n]] - w_[v[0]]);
    }
    const std::optional<PlanarMobius> planar = fitPlanarMobius(from, to);
    bool planarFits = planar.has_value();
    for (Index c = 0; c < degree && planarFits; ++c) {
      const Index u = mesh_.faceVertex(f, c);
      const Vector3 d = w_[u] - w_[v[0]];
      const Complex image = applyPlanar(*planar, inPlane(turn * (q_[u] - q_[v[0]])));
      // Both polygons must lie in their planes: the map in the plane sees projections only.
      if (std::abs(d.dot(normal1)) > kConcyclicTolerance * size ||
          std::abs((q_[u] - q_[v[0]]).dot(normal0)) > kConcyclicTolerance * restSize ||
          std::abs(image - inPlane(d)) > kPolygonTolerance * size) {
        planarFits = false;
      }
    }
    // The family: rotations about the rest circle through the picks, seen from each corner.
    const Vector3 p0 = q_[v[0]];
    auto reciprocalOf = [](const Vector3& u) { return Vector3(-u / u.squaredNorm()); };
    const Vector3 axis = (reciprocalOf(q_[v[2]] - p0) - reciprocalOf(q_[v[1]] - p0)).normalized();
    for (Index c = 0; c < degree; ++c) {
      const Index u = mesh_.faceVertex(f, c);
      FamilyCorner& corner = corners[first + c];
      if (u == v[0]) {
        corner.axis = axis;
      } else {
        const Quaternion d = Quaternion::imaginary(q_[u] - p0);
        corner.axis = (d.inverse() * Quaternion::imaginary(axis) * d).vec();
      }
      if (planarFits) {
        const Complex xi =
            1.0 / ((*planar)(1, 0) * inPlane(turn * (q_[u] - q_[v[0]])) + (*planar)(1, 1));
        corner.base = rho * Quaternion(xi.real(), -xi.imag() * normal1.x(),
                                       -xi.imag() * normal1.y(), -xi.imag() * normal1.z());
      }
    }
    if (planarFits) return;

    // A non-planar image: the map through a fourth vertex off the circle, checked on the rest.
    Index fourth = -1;
    double farthest = 0.0;
    for (Index c = 0; c < degree; ++c) {
      const Index u = mesh_.faceVertex(f, c);
      const double d = circleDistance(q_[v[0]], q_[v[1]], q_[v[2]], q_[u]);
      if (d > farthest) {
        farthest = d;
        fourth = u;
      }
    }
    std::optional<SpaceMobius> map;
    if (fourth >= 0 && !concyclic) {
      map = fitSpaceMobius({q_[v[0]], q_[v[1]], q_[v[2]], q_[fourth]},
                           {w_[v[0]], w_[v[1]], w_[v[2]], w_[fourth]});
    }
    for (Index c = 0; c < degree && map; ++c) {
      const Index u = mesh_.faceVertex(f, c);
      if ((map->apply(q_[u]) - w_[u]).norm() > kPolygonTolerance * size) map.reset();
    }
    if (!map) {
      throw IncompatibleMeshesError(
          "face " + std::to_string(f) +
          " is not an orientation-preserving Möbius image of itself in the second pose (its "
          "cross-ratios differ), so no piecewise Möbius map relates the poses");
    }
    for (Index c = 0; c < degree; ++c) {
      corners[first + c].base = map->cornerReciprocal(q_[mesh_.faceVertex(f, c)]);
    }
  }

  void extract() {
    const Index F = mesh_.numFaces();
    frames_.centre.assign(F, Vector3::Zero());
    frames_.inverseSize.assign(F, 1.0);
    for (Index f = 0; f < F; ++f) {
      const Index degree = mesh_.faceDegree(f);
      for (Index c = 0; c < degree; ++c) frames_.centre[f] += q_[mesh_.faceVertex(f, c)] / degree;
      double size = 0.0;
      for (Index c = 0; c < degree; ++c) {
        size = std::max(size, (q_[mesh_.faceVertex(f, c)] - frames_.centre[f]).norm());
      }
      frames_.inverseSize[f] = 1.0 / size;
    }
    std::vector<FamilyCorner> corners(mesh_.numHalfedges());
    std::vector<char> free(F, 0);
    for (Index f = 0; f < F; ++f) {
      bool isFree = false;
      initialFace(f, corners, isFree);
      free[f] = isFree;
    }
    // Consistent signs first, as in the plane.
    alignFaceSigns(
        mesh_,
        [&](Index g, Index f, const Flap& flap) {
          double agreement = 0.0;
          for (Index v : {flap.i, flap.k}) {
            agreement += corners[cornerOf(mesh_, g, v)].base.coeffs().dot(
                corners[cornerOf(mesh_, f, v)].base.coeffs());
          }
          return agreement;
        },
        [&](Index g) {
          for (Index c = 0; c < mesh_.faceDegree(g); ++c) {
            FamilyCorner& corner = corners[mesh_.faces().offsets[g] + c];
            corner.base = -corner.base;
          }
        });
    // AMAP over the family parameters (one angle per free face).
    std::vector<CornerPair> pairs;
    for (const Flap& flap : mesh_.interiorFlaps()) {
      for (Index v : {flap.i, flap.k}) {
        pairs.push_back({flap.f, flap.g, cornerOf(mesh_, flap.f, v), cornerOf(mesh_, flap.g, v)});
      }
    }
    LeastSquaresProblem amap;
    amap.layout.addNodes(F, 1);
    for (Index f = 0; f < F; ++f) {
      if (!free[f]) amap.layout.fix(f);
    }
    amap.energies.push_back(std::make_unique<FamilyDifferences>(pairs, corners));
    Vector theta = Vector::Zero(F);
    {
      ConstrainedGaussNewton solver(amap, leastSquaresOptions(options_.maxIterations));
      extractionIterations_ = solver.solve(theta).iterations;
    }
    for (const Flap& flap : mesh_.interiorFlaps()) {
      const Quaternion Xfk = corners[cornerOf(mesh_, flap.f, flap.k)].at(theta[flap.f]);
      const Quaternion Xgk = corners[cornerOf(mesh_, flap.g, flap.k)].at(theta[flap.g]);
      const Quaternion gamma = Xgk * Xfk.inverse();
      checkBranch(flap, quaternionAngle(gamma));
      gamma_.push_back(gamma);
      const Quaternion qik = Quaternion::imaginary(q_[flap.k] - q_[flap.i]);
      flaps_.push_back({flap.f, flap.g, frames_.local(flap.f, q_[flap.i]),
                        frames_.local(flap.f, q_[flap.k]), frames_.local(flap.g, q_[flap.i]),
                        frames_.local(flap.g, q_[flap.k]), qik, qik.inverse() * qik.norm()});
    }
    gammaT_ = gamma_;
    conjugatedT_ = gamma_;
  }

  void buildProblems() {
    const Index F = mesh_.numFaces();
    identity_ = Vector::Zero(8 * F);
    for (Index f = 0; f < F; ++f) identity_[8 * f + 4] = 1.0;
    const std::vector<Index> gauge = gaugeFaces(mesh_);
    std::vector<char> fixed(F, 0);
    for (Index f : gauge) fixed[f] = 1;
    std::vector<Index> moving;
    for (Index f = 0; f < F; ++f) {
      if (!fixed[f]) moving.push_back(f);
    }
    for (LeastSquaresProblem* problem : {&prescription_, &full_}) {
      problem->layout.addNodes(F, 8);
      for (Index f : gauge) problem->layout.fix(f);
      problem->energies.push_back(
          std::make_unique<SpacePrescription>(flaps_, gammaT_, conjugatedT_));
    }
    full_.constraints.push_back(std::make_unique<SpaceCompatibility>(flaps_));
    full_.constraints.push_back(std::make_unique<SpaceImaginaryPreserving>(moving));
    for (PeriodCycle& cycle : periodCycles(mesh_)) {
      full_.constraints.push_back(
          std::make_unique<SpacePeriod>(mesh_, std::move(cycle), q_, frames_));
    }
    if (options_.metricConformal) {
      full_.constraints.push_back(std::make_unique<SpaceModulus>(flaps_, gammaT_));
    }
    leastSquares_ = std::make_unique<ConstrainedGaussNewton>(prescription_, leastSquaresOptions(3));
    constrained_ = std::make_unique<ConstrainedGaussNewton>(full_, reconstructionOptions(options_));
  }

  // Sphere construction from four anchors; concyclic anchors use a virtual fourth point above
  // the circle's centre on both sides.
  static std::optional<SpaceMobius> fitAnchors(std::array<Vector3, 4> from,
                                               std::array<Vector3, 4> to, bool virtualFourth) {
    if (virtualFourth) {
      for (std::array<Vector3, 4>* p : {&from, &to}) {
        const Vector3 a = (*p)[1] - (*p)[0], b = (*p)[2] - (*p)[0], n = a.cross(b);
        if (!(n.squaredNorm() > 0.0)) return std::nullopt;
        const Vector3 centre =
            (*p)[0] +
            (b.squaredNorm() * n.cross(a) + a.squaredNorm() * b.cross(n)) / (2.0 * n.squaredNorm());
        (*p)[3] = centre + n.normalized() * ((*p)[0] - centre).norm();
      }
    }
    return fitSpaceMobius(from, to);
  }

  void fitGlobal() {
    componentVertices_ = componentVertexLists(mesh_);
    for (Index c = 0; c < mesh_.numComponents(); ++c) {
      std::array<Index, 4> anchor = chooseAnchors(mesh_, c, q_, w_);
      bool virtualFourth = anchor[3] < 0;
      if (virtualFourth) anchor[3] = anchor[0];
      std::array<Vector3, 4> from, to;
      for (int n = 0; n < 4; ++n) {
        from[n] = q_[anchor[n]];
        to[n] = w_[anchor[n]];
      }
      std::optional<SpaceMobius> global = fitAnchors(from, to, virtualFourth);
      if (!global && !virtualFourth) {
        virtualFourth = true;
        global = fitAnchors(from, to, true);
      }
      if (!global) {
        throw IncompatibleMeshesError("vertices " + std::to_string(anchor[0]) + ", " +
                                      std::to_string(anchor[1]) + " and " +
                                      std::to_string(anchor[2]) +
                                      " are collinear or coincide in one pose: no global "
                                      "Möbius part");
      }
      anchors_.push_back(anchor);
      virtualFourth_.push_back(virtualFourth);
      logGlobal_.push_back(spaceLogarithm(*global));
    }
  }

  static constexpr double kPolygonTolerance = 1e-5;
  // Only a (numerically) exactly concyclic face has the free family: the family's corners
  // rotate every vertex about the circle of three, which moves a vertex just off it.
  static constexpr double kConcyclicTolerance = 1e-10;

  const PolygonMesh& mesh_;
  std::vector<Vector3> q_, w_;
  InterpolationOptions options_;
  EdgeIntegrator integrator_;
  int extractionIterations_ = 0;
  FaceFrames frames_;
  std::vector<SpaceFlap> flaps_;
  std::vector<Quaternion> gamma_, gammaT_, conjugatedT_;
  Vector identity_;
  LeastSquaresProblem prescription_, full_;
  std::unique_ptr<ConstrainedGaussNewton> leastSquares_, constrained_;
  std::vector<std::array<Index, 4>> anchors_;
  std::vector<char> virtualFourth_;
  std::vector<Eigen::Matrix<double, 8, 8>> logGlobal_;
  std::vector<std::vector<Index>> componentVertices_;
};

}  // namespace

std::unique_ptr<InterpolationEngine> makeSpaceEngine(const PolygonMesh& mesh,
                                                     std::vector<Vector3> q, std::vector<Vector3> w,
                                                     const InterpolationOptions& options) {
  return std::make_unique<SpaceEngine>(mesh, std::move(q), std::move(w), options);
}

}  // namespace moebius::detail
