// Quaternionic deformation (paper sections 5 and 6) in the CV and the ED systems.
#include <Eigen/Eigenvalues>
#include <Eigen/Geometry>
#include <Eigen/SparseCholesky>
#include <array>
#include <cmath>
#include <numeric>

#include "deform_internal.h"
#include "jet.h"
#include "moebius/algebra.h"
#include "residual_blocks.h"

namespace moebius::detail {
namespace {

inline Vector3 pointAt(const Vector& x, Index offset) {
  return {x[offset], x[offset + 1], x[offset + 2]};
}
// d(0, w) / dw: the 4x3 embedding of a 3D vector as an imaginary quaternion.
inline Eigen::Matrix<double, 4, 3> imaginaryEmbedding() {
  Eigen::Matrix<double, 4, 3> m = Eigen::Matrix<double, 4, 3>::Zero();
  m.bottomRows<3>().setIdentity();
  return m;
}

// Node numbering shared by both systems: a quaternion node per reciprocal (face corner in CV,
// vertex in ED), then a 3-real position node per vertex, then (ED with polygons) a quaternion
// conjugator per quadruple of a face that is not circular, then (ED exact MC) a quaternion edge
// deviation per extended edge. Offsets into x follow from the sizes; the AMAP layout is a prefix of
// the exact one.
struct SpaceNodes {
  Index numReciprocals;
  Index numVertices;
  Index numConjugators = 0;
  Index reciprocal(Index r) const { return r; }
  Index w(Index v) const { return numReciprocals + v; }
  Index u(Index t) const { return numReciprocals + numVertices + t; }
  Index e(Index p) const { return numReciprocals + numVertices + numConjugators + p; }
  Index reciprocalOffset(Index r) const { return 4 * r; }
  Index wOffset(Index v) const { return 4 * numReciprocals + 3 * v; }
  Index uOffset(Index t) const { return 4 * numReciprocals + 3 * numVertices + 4 * t; }
  Index eOffset(Index p) const {
    return 4 * numReciprocals + 3 * numVertices + 4 * numConjugators + 4 * p;
  }
};

// Edge map between two reciprocals A (at i) and B (at k): conj(A) q_ik B - (0, w_k - w_i), in
// CV a hard constraint scaled by 1 / |q_ik|, in ED the AMAP energy (unscaled).
struct EdgeMapBlock {
  Index a, b;  // reciprocal indices
  Index i, k;  // vertices
  // CV: the polygon (index into EdgeMapResiduals' pinned polygons) when all its vertices are
  // pinned, -1 otherwise; a and b are its corners ca and cb.
  Index pinnedPolygon = -1;
  int ca = 0, cb = 0;
};

// A polygon with every vertex pinned: its targets decide whether one Möbius map takes the rest
// polygon to them, and rounding (float32, a file) breaks that by ~1e-8. The map M with M(q_c) =
// w_c for c = 0, 1, 2 that brings q_3 nearest w_3: inverted about q_0 and w_0 it is a similarity
// fixed by two points up to a rotation about their axis, fitted to the third. Writes M(q_c) for
// every corner when each is within kPinnedRoundOff of the face's size of w_c (the face's
// compatibility then holds exactly for M), else the targets themselves.
void roundOffMoebiusTargets(const std::vector<Vector3>& q, const std::vector<Vector3>& w,
                            std::vector<Vector3>& fitted) {
  fitted = w;
  const size_t n = q.size();
  auto invert = [](const Vector3& centre, const Vector3& p) {
    const Vector3 d = p - centre;
    return Vector3(centre + d / d.squaredNorm());
  };
  std::vector<Vector3> restImage(n), targetImage(n);
  for (size_t c = 1; c < n; ++c) {
    restImage[c] = invert(q[0], q[c]);
    targetImage[c] = invert(w[0], w[c]);
  }
  const Vector3 restAxis = restImage[2] - restImage[1];
  const Vector3 targetAxis = targetImage[2] - targetImage[1];
  if (restAxis.norm() == 0.0 || targetAxis.norm() == 0.0) return;
  const double scale = targetAxis.norm() / restAxis.norm();
  const Eigen::Quaterniond align = Eigen::Quaterniond::FromTwoVectors(restAxis, targetAxis);
  const Vector3 axis = targetAxis.normalized();
  auto across = [&](const Vector3& v) { return Vector3(v - v.dot(axis) * axis); };
  const Vector3 from = across(align * (restImage[3] - restImage[1]));
  const Vector3 to = across(targetImage[3] - targetImage[1]);
  // On a circle through the first three the fourth point fixes no rotation, nor needs one.
  const double turn = from.norm() > 0.0 && to.norm() > 0.0
                          ? std::atan2(axis.dot(from.cross(to)), from.dot(to))
                          : 0.0;
  const Eigen::Quaterniond rotation = Eigen::AngleAxisd(turn, axis) * align;
  double size = 0.0;
  for (size_t c = 1; c < n; ++c) size = std::max(size, (w[c] - w[0]).norm());
  std::vector<Vector3> mapped(n);
  mapped[0] = w[0];
  for (size_t c = 1; c < n; ++c) {
    const Vector3 similar = targetImage[1] + scale * (rotation * (restImage[c] - restImage[1]));
    mapped[c] = invert(w[0], similar);
    if (!((mapped[c] - w[c]).norm() <= kPinnedRoundOff * size)) return;
  }
  fitted = mapped;
}

class EdgeMapResiduals final : public ResidualSet {
 public:
  // `targetScales` (per block, or null for none) is read at every evaluation, so a persistent
  // solve can update it with its targets.
  EdgeMapResiduals(std::vector<EdgeMapBlock> blocks, const std::vector<Vector3>& q, SpaceNodes n,
                   bool relative, std::vector<std::vector<Index>> pinnedPolygons = {},
                   const std::vector<double>* targetScales = nullptr)
      : blocks_(std::move(blocks)),
        q_(q),
        n_(n),
        relative_(relative),
        pinnedPolygons_(std::move(pinnedPolygons)),
        targetScales_(targetScales) {}
  Index numBlocks() const override { return static_cast<Index>(blocks_.size()); }
  int residualsPerBlock() const override { return 4; }
  int nodesPerBlock() const override { return 4; }
  void blockNodes(Index b, Index* nodes) const override {
    const EdgeMapBlock& m = blocks_[b];
    nodes[0] = n_.reciprocal(m.a);
    nodes[1] = n_.reciprocal(m.b);
    nodes[2] = n_.w(m.i);
    nodes[3] = n_.w(m.k);
  }
  void evaluate(Index b, const Vector& x, double* residual, double* jacobian) const override {
    const EdgeMapBlock& m = blocks_[b];
    const Vector3 edge = q_[m.k] - q_[m.i];
    const double scale = relative_ ? 1.0 / edge.norm() : 1.0;
    const Quaternion qik = Quaternion::imaginary(edge);
    const Quaternion A = quaternionAt(x, n_.reciprocalOffset(m.a));
    const Quaternion B = quaternionAt(x, n_.reciprocalOffset(m.b));
    Vector3 w = pointAt(x, n_.wOffset(m.k)) - pointAt(x, n_.wOffset(m.i));
    if (m.pinnedPolygon >= 0) {
      const std::vector<Index>& polygon = pinnedPolygons_[m.pinnedPolygon];
      std::vector<Vector3> rest(polygon.size()), targets(polygon.size()), fitted;
      for (size_t c = 0; c < polygon.size(); ++c) {
        rest[c] = q_[polygon[c]];
        targets[c] = pointAt(x, n_.wOffset(polygon[c]));
      }
      roundOffMoebiusTargets(rest, targets, fitted);
      w = fitted[m.cb] - fitted[m.ca];
    } else if (targetScales_) {
      w *= (*targetScales_)[b];
    }
    putQuaternion(residual, (A.conj() * qik * B - Quaternion::imaginary(w)) * scale);
    if (!jacobian) return;
    putBlock(jacobian, 14, 0, 0, (qik * B).rightMatrix() * conjugationMatrix() * scale);
    putBlock(jacobian, 14, 0, 4, (A.conj() * qik).leftMatrix() * scale);
    putBlock(jacobian, 14, 0, 8, imaginaryEmbedding() * scale);
    putBlock(jacobian, 14, 0, 11, -imaginaryEmbedding() * scale);
  }
  // Bilinear in the reciprocals, linear in the positions; a pinned polygon's fitted targets are
  // not (the solver differences those blocks).
  bool addCurvature(Index b, const Vector& x, const double* weights,
                    double* hessian) const override {
    (void)x;
    const EdgeMapBlock& m = blocks_[b];
    if (m.pinnedPolygon >= 0) return false;
    const Vector3 edge = q_[m.k] - q_[m.i];
    const double scale = relative_ ? 1.0 / edge.norm() : 1.0;
    const Quaternion w(weights[0], weights[1], weights[2], weights[3]);
    addMixedBlock(hessian, 14, 4, 0,
                  scale * bilinearReciprocalBlock(Quaternion::imaginary(edge), w));
    return true;
  }

 private:
  std::vector<EdgeMapBlock> blocks_;
  const std::vector<Vector3>& q_;
  SpaceNodes n_;
  bool relative_;
  std::vector<std::vector<Index>> pinnedPolygons_;  // vertices in face order
  const std::vector<double>* targetScales_;
};

// weight (X_b - X_a) for pairs of reciprocals: CV AMAP (corners of one vertex in neighbouring
// faces), CV inversion (corners of one face) and ED inversion (vertices of one edge).
class ReciprocalDifferences final : public ResidualSet {
 public:
  ReciprocalDifferences(std::vector<std::pair<Index, Index>> pairs, double weight, SpaceNodes n)
      : pairs_(std::move(pairs)), weight_(weight), n_(n) {}
  Index numBlocks() const override { return static_cast<Index>(pairs_.size()); }
  int residualsPerBlock() const override { return 4; }
  int nodesPerBlock() const override { return 2; }
  void blockNodes(Index b, Index* nodes) const override {
    nodes[0] = n_.reciprocal(pairs_[b].first);
    nodes[1] = n_.reciprocal(pairs_[b].second);
  }
  void evaluate(Index b, const Vector& x, double* residual, double* jacobian) const override {
    const Quaternion A = quaternionAt(x, n_.reciprocalOffset(pairs_[b].first));
    const Quaternion B = quaternionAt(x, n_.reciprocalOffset(pairs_[b].second));
    putQuaternion(residual, (B - A) * weight_);
    if (!jacobian) return;
    putBlock(jacobian, 8, 0, 0, -weight_ * Eigen::Matrix4d::Identity());
    putBlock(jacobian, 8, 0, 4, weight_ * Eigen::Matrix4d::Identity());
  }
  // Linear: no curvature.
  bool addCurvature(Index, const Vector&, const double*, double*) const override { return true; }

 private:
  std::vector<std::pair<Index, Index>> pairs_;
  double weight_;
  SpaceNodes n_;
};

// CV exact MC: |X_b|^2 - |X_a|^2 = 0 for corners of one vertex in neighbouring faces.
class EqualModulusConstraints final : public ResidualSet {
 public:
  EqualModulusConstraints(std::vector<std::pair<Index, Index>> pairs, SpaceNodes n)
      : pairs_(std::move(pairs)), n_(n) {}
  Index numBlocks() const override { return static_cast<Index>(pairs_.size()); }
  int residualsPerBlock() const override { return 1; }
  int nodesPerBlock() const override { return 2; }
  void blockNodes(Index b, Index* nodes) const override {
    nodes[0] = n_.reciprocal(pairs_[b].first);
    nodes[1] = n_.reciprocal(pairs_[b].second);
  }
  void evaluate(Index b, const Vector& x, double* residual, double* jacobian) const override {
    const Vector4 A = quaternionAt(x, n_.reciprocalOffset(pairs_[b].first)).coeffs();
    const Vector4 B = quaternionAt(x, n_.reciprocalOffset(pairs_[b].second)).coeffs();
    residual[0] = B.squaredNorm() - A.squaredNorm();
    if (!jacobian) return;
    for (int c = 0; c < 4; ++c) {
      jacobian[c] = -2.0 * A[c];
      jacobian[4 + c] = 2.0 * B[c];
    }
  }
  bool addCurvature(Index, const Vector&, const double* weights, double* hessian) const override {
    for (int c = 0; c < 4; ++c) {
      hessian[c * 8 + c] -= 2.0 * weights[0];
      hessian[(4 + c) * 8 + 4 + c] += 2.0 * weights[0];
    }
    return true;
  }

 private:
  std::vector<std::pair<Index, Index>> pairs_;
  SpaceNodes n_;
};

// ED exact MC: conj(Y_i) q_ik Y_k - e_ik (0, w_k - w_i) = 0 (scaled by 1 / |q_ik|) and
// |e_ik|^2 - 1 = 0, so every edge scales by |Y_i| |Y_k| (the conformal factors).
class SpaceDeviationConstraints final : public ResidualSet {
 public:
  SpaceDeviationConstraints(std::vector<VertexPair> pairs, const std::vector<Vector3>& q,
                            SpaceNodes n)
      : pairs_(std::move(pairs)), q_(q), n_(n) {}
  Index numBlocks() const override { return static_cast<Index>(pairs_.size()); }
  int residualsPerBlock() const override { return 4; }
  int nodesPerBlock() const override { return 5; }
  void blockNodes(Index b, Index* nodes) const override {
    nodes[0] = n_.reciprocal(pairs_[b].i);
    nodes[1] = n_.reciprocal(pairs_[b].k);
    nodes[2] = n_.w(pairs_[b].i);
    nodes[3] = n_.w(pairs_[b].k);
    nodes[4] = n_.e(b);
  }
  void evaluate(Index b, const Vector& x, double* residual, double* jacobian) const override {
    const VertexPair& p = pairs_[b];
    const Vector3 edge = q_[p.k] - q_[p.i];
    const double scale = 1.0 / edge.norm();
    const Quaternion qik = Quaternion::imaginary(edge);
    const Quaternion A = quaternionAt(x, n_.reciprocalOffset(p.i));
    const Quaternion B = quaternionAt(x, n_.reciprocalOffset(p.k));
    const Quaternion W =
        Quaternion::imaginary(pointAt(x, n_.wOffset(p.k)) - pointAt(x, n_.wOffset(p.i)));
    const Quaternion e = quaternionAt(x, n_.eOffset(b));
    putQuaternion(residual, (A.conj() * qik * B - e * W) * scale);
    if (!jacobian) return;
    putBlock(jacobian, 18, 0, 0, (qik * B).rightMatrix() * conjugationMatrix() * scale);
    putBlock(jacobian, 18, 0, 4, (A.conj() * qik).leftMatrix() * scale);
    const Eigen::Matrix<double, 4, 3> dw = e.leftMatrix() * imaginaryEmbedding() * scale;
    putBlock(jacobian, 18, 0, 8, dw);
    putBlock(jacobian, 18, 0, 11, -dw);
    putBlock(jacobian, 18, 0, 14, -W.rightMatrix() * scale);
  }
  // Bilinear: (A, B) as in EdgeMapResiduals, and -<w, e W> gives the (e, w_k) block -L(w) C E
  // (the gradient in e is -w conj(W)), +that for w_i.
  bool addCurvature(Index b, const Vector& x, const double* weights,
                    double* hessian) const override {
    (void)x;
    const VertexPair& p = pairs_[b];
    const Vector3 edge = q_[p.k] - q_[p.i];
    const double scale = 1.0 / edge.norm();
    const Quaternion w(weights[0], weights[1], weights[2], weights[3]);
    addMixedBlock(hessian, 18, 4, 0,
                  scale * bilinearReciprocalBlock(Quaternion::imaginary(edge), w));
    const Eigen::Matrix<double, 4, 3> ew =
        scale * w.leftMatrix() * conjugationMatrix() * imaginaryEmbedding();
    addMixedBlock(hessian, 18, 14, 11, -ew);
    addMixedBlock(hessian, 18, 14, 8, ew);
    return true;
  }

 private:
  std::vector<VertexPair> pairs_;
  const std::vector<Vector3>& q_;
  SpaceNodes n_;
};

// |e|^2 - 1 = 0 for the listed ones of the consecutive quaternion nodes from `firstNode` (edge
// deviations, polygon conjugators).
class UnitQuaternionConstraints final : public ResidualSet {
 public:
  UnitQuaternionConstraints(std::vector<Index> members, Index firstNode, Index firstOffset)
      : members_(std::move(members)), firstNode_(firstNode), firstOffset_(firstOffset) {}
  Index numBlocks() const override { return static_cast<Index>(members_.size()); }
  int residualsPerBlock() const override { return 1; }
  int nodesPerBlock() const override { return 1; }
  void blockNodes(Index b, Index* nodes) const override { nodes[0] = firstNode_ + members_[b]; }
  void evaluate(Index b, const Vector& x, double* residual, double* jacobian) const override {
    const Vector4 e = quaternionAt(x, firstOffset_ + 4 * members_[b]).coeffs();
    residual[0] = e.squaredNorm() - 1.0;
    if (jacobian) {
      for (int c = 0; c < 4; ++c) jacobian[c] = 2.0 * e[c];
    }
  }
  bool addCurvature(Index, const Vector&, const double* weights, double* hessian) const override {
    for (int c = 0; c < 4; ++c) hessian[c * 4 + c] += 2.0 * weights[0];
    return true;
  }

 private:
  std::vector<Index> members_;
  Index firstNode_;
  Index firstOffset_;
};

// Whether some unit u gives cr u = u rest up to kPinnedRoundOff: conjugate quaternions share
// their real part and the length of their imaginary part.
bool conjugateToRoundOff(const Quaternion& cr, const Quaternion& rest) {
  const double scale = kPinnedRoundOff * std::max(1.0, rest.coeffs().norm());
  return std::abs(cr.r() - rest.r()) <= scale &&
         std::abs(cr.coeffs().tail<3>().norm() - rest.coeffs().tail<3>().norm()) <= scale;
}

// One Möbius map per polygon that is not circular (ED; circular ones: CircleCrossRatioConstraints):
// a Möbius map of space changes the quaternionic cross-ratio cr = A B^-1 C D^-1 of a quadruple
// (i, j, k, l) (A = w_i - w_j, B = w_j - w_k, C = w_k - w_l, D = w_l - w_i) only by conjugation,
// so cr u = u cr0 with a unit conjugator u per quadruple. The invariants |cr| and Re(cr) alone
// lose rank where cr0 is nearly real (|vec cr|^2 = 0 is a squared condition). The residual is
// dimensionless: multiplied out by |B|^2 |D|^2 it would grow with the 4th power of the
// stretch next to a moved pin.
class SpaceCrossRatioConstraints final : public ResidualSet {
 public:
  struct Quadruple {
    Index v[4];
    Quaternion rest;  // cr0
    bool pinned;      // all four positions fixed
  };
  SpaceCrossRatioConstraints(std::vector<Quadruple> quadruples, SpaceNodes n)
      : quadruples_(std::move(quadruples)), n_(n) {}
  Index numBlocks() const override { return static_cast<Index>(quadruples_.size()); }
  int residualsPerBlock() const override { return 4; }
  int nodesPerBlock() const override { return 5; }
  void blockNodes(Index b, Index* nodes) const override {
    for (int c = 0; c < 4; ++c) nodes[c] = n_.w(quadruples_[b].v[c]);
    nodes[4] = n_.u(b);
  }
  void evaluate(Index b, const Vector& x, double* residual, double* jacobian) const override {
    const Quadruple& t = quadruples_[b];
    Vector3 w[4];
    for (int c = 0; c < 4; ++c) w[c] = pointAt(x, n_.wOffset(t.v[c]));
    const Vector3 bv = w[1] - w[2], dv = w[3] - w[0];
    const Quaternion A = Quaternion::imaginary(w[0] - w[1]), B = Quaternion::imaginary(bv);
    const Quaternion C = Quaternion::imaginary(w[2] - w[3]), D = Quaternion::imaginary(dv);
    const Quaternion u = quaternionAt(x, n_.uOffset(b));
    const double b2 = bv.squaredNorm(), d2 = dv.squaredNorm();
    const double inverseNorm = 1.0 / (b2 * d2);
    // cr = A B^-1 C D^-1 = A conj(B) C conj(D) / (|B|^2 |D|^2).
    const Quaternion cr = A * B.conj() * C * D.conj() * inverseNorm;
    if (t.pinned && conjugateToRoundOff(cr, t.rest)) {
      // Four pins and no unknown but u: the targets meet the condition up to their round-off.
      std::fill(residual, residual + 4, 0.0);
      if (jacobian) std::fill(jacobian, jacobian + 4 * 16, 0.0);
      return;
    }
    const Quaternion crU = cr * u;
    putQuaternion(residual, crU - u * t.rest);
    if (!jacobian) return;
    // By A, B, C, D (conj of an imaginary quaternion is its negative), then by vertex.
    const Eigen::Matrix<double, 4, 3> E = imaginaryEmbedding();
    const Eigen::Matrix<double, 4, 3> byA =
        (B.conj() * C * D.conj() * u).rightMatrix() * E * inverseNorm;
    const Eigen::Matrix<double, 4, 3> byB =
        -A.leftMatrix() * (C * D.conj() * u).rightMatrix() * E * inverseNorm -
        (2.0 / b2) * crU.coeffs() * bv.transpose();
    const Eigen::Matrix<double, 4, 3> byC =
        (A * B.conj()).leftMatrix() * (D.conj() * u).rightMatrix() * E * inverseNorm;
    const Eigen::Matrix<double, 4, 3> byD =
        -(A * B.conj() * C).leftMatrix() * u.rightMatrix() * E * inverseNorm -
        (2.0 / d2) * crU.coeffs() * dv.transpose();
    putBlock(jacobian, 16, 0, 0, byA - byD);
    putBlock(jacobian, 16, 0, 3, byB - byA);
    putBlock(jacobian, 16, 0, 6, byC - byB);
    putBlock(jacobian, 16, 0, 9, byD - byC);
    putBlock(jacobian, 16, 0, 12, cr.leftMatrix() - t.rest.rightMatrix());
  }
  // Exact: the forward differences that the solver would take otherwise, with a step relative
  // to the positions' norm, are off by the step over the edge length (12% on beast's quads).
  bool addCurvature(Index b, const Vector& x, const double* weights,
                    double* hessian) const override {
    const Quadruple& t = quadruples_[b];
    Vector3 w[4];
    for (int c = 0; c < 4; ++c) w[c] = pointAt(x, n_.wOffset(t.v[c]));
    // cr = F0 F1 F2 F3 s with the edge factors F_k = w_k - w_k+1 (so B = F1, D = F3; conj of
    // an imaginary quaternion is its negative) and s = 1 / (|F1|^2 |F3|^2).
    Vector3 f[4];
    Quaternion F[4];
    for (int k = 0; k < 4; ++k) {
      f[k] = w[k] - w[(k + 1) % 4];
      F[k] = Quaternion::imaginary(f[k]);
    }
    const double b2 = f[1].squaredNorm(), d2 = f[3].squaredNorm();
    const double s = 1.0 / (b2 * d2);
    // The product with factor i's (and j's) coordinate alpha (beta) in place of the factor.
    auto product = [&](int i, int alpha, int j, int beta) {
      Quaternion p = Quaternion::identity();
      for (int k = 0; k < 4; ++k) {
        Vector3 unit = Vector3::Zero();
        if (k == i) unit[alpha] = 1.0;
        if (k == j) unit[beta] = 1.0;
        p = p * (k == i || k == j ? Quaternion::imaginary(unit) : F[k]);
      }
      return p;
    };
    const Quaternion P = product(-1, 0, -1, 0);
    if (t.pinned && conjugateToRoundOff(P * s, t.rest)) return true;  // evaluate's zeros
    const Quaternion lambda(weights[0], weights[1], weights[2], weights[3]);
    const Quaternion u = quaternionAt(x, n_.uOffset(b));
    // <lambda, cr u> = <lambda conj(u), cr>: only cr is curved, and only in the positions.
    const Vector4 mu = (lambda * u.conj()).coeffs();
    using Factors = Eigen::Matrix<double, 12, 1>;
    Eigen::Matrix<double, 12, 12> curvature = Eigen::Matrix<double, 12, 12>::Zero();
    Eigen::Matrix<double, 12, 4> crByFactor;  // d cr / d factor coordinate, one per row
    Factors phiGradient, sGradient = Factors::Zero();
    sGradient.segment<3>(3) = -2.0 * s / b2 * f[1];
    sGradient.segment<3>(9) = -2.0 * s / d2 * f[3];
    for (int i = 0; i < 4; ++i) {
      for (int alpha = 0; alpha < 3; ++alpha) {
        const Vector4 byCoordinate = product(i, alpha, -1, 0).coeffs();
        phiGradient[3 * i + alpha] = mu.dot(byCoordinate);
        crByFactor.row(3 * i + alpha) =
            (s * byCoordinate + sGradient[3 * i + alpha] * P.coeffs()).transpose();
        for (int j = i + 1; j < 4; ++j) {
          for (int beta = 0; beta < 3; ++beta) {
            const double value = s * mu.dot(product(i, alpha, j, beta).coeffs());
            curvature(3 * i + alpha, 3 * j + beta) = value;
            curvature(3 * j + beta, 3 * i + alpha) = value;
          }
        }
      }
    }
    // Hess s in (F1, F3), times phi = <mu, P>.
    const double phi = mu.dot(P.coeffs());
    const Eigen::Matrix3d I = Eigen::Matrix3d::Identity();
    curvature.block<3, 3>(3, 3) +=
        phi * s * (8.0 / (b2 * b2) * f[1] * f[1].transpose() - 2.0 / b2 * I);
    curvature.block<3, 3>(9, 9) +=
        phi * s * (8.0 / (d2 * d2) * f[3] * f[3].transpose() - 2.0 / d2 * I);
    const Eigen::Matrix3d crossS = phi * 4.0 * s / (b2 * d2) * f[1] * f[3].transpose();
    curvature.block<3, 3>(3, 9) += crossS;
    curvature.block<3, 3>(9, 3) += crossS.transpose();
    curvature += sGradient * phiGradient.transpose() + phiGradient * sGradient.transpose();
    // Mixed in (factor, u): <lambda, (d cr) e_d> for the basis quaternions e_d.
    Eigen::Matrix<double, 12, 4> mixed;
    for (int row = 0; row < 12; ++row) {
      const Quaternion byCoordinate = Quaternion::fromVector(crByFactor.row(row).transpose());
      mixed.row(row) = (byCoordinate.conj() * lambda).coeffs().transpose();
    }
    // Factors to vertices: F_k = w_k - w_k+1.
    Eigen::Matrix<double, 12, 12> byVertex = Eigen::Matrix<double, 12, 12>::Zero();
    for (int k = 0; k < 4; ++k) {
      byVertex.block<3, 3>(3 * k, 3 * k) = I;
      byVertex.block<3, 3>(3 * k, 3 * ((k + 1) % 4)) = -I;
    }
    const Eigen::Matrix<double, 12, 12> positions = byVertex.transpose() * curvature * byVertex;
    for (int r = 0; r < 12; ++r) {
      for (int c = 0; c < 12; ++c) hessian[r * 16 + c] += positions(r, c);
    }
    addMixedBlock(hessian, 16, 0, 12, byVertex.transpose() * mixed);
    return true;
  }

 private:
  std::vector<Quadruple> quadruples_;
  SpaceNodes n_;
};

template <typename S>
using Point = std::array<S, 3>;
template <typename S>
Point<S> operator-(const Point<S>& a, const Point<S>& b) {
  return {a[0] - b[0], a[1] - b[1], a[2] - b[2]};
}
template <typename S>
S dot(const Point<S>& a, const Point<S>& b) {
  return a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
}
template <typename S>
Point<S> cross(const Point<S>& a, const Point<S>& b) {
  return {a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]};
}
template <typename S>
Point<S> scaled(const Point<S>& a, const S& s) {
  return {a[0] * s, a[1] * s, a[2] * s};
}

// The cross-ratio cr of the quadruple (0, p1, p2, p3) in the frame of the circle through its
// first three points: (Re cr, vec cr . n, vec cr . m) with n the circle's unit normal and m the
// unit normal to the circle's tangent t at 0 in its plane. vec cr is always orthogonal to t (to
// round-off, for any four points), so these three numbers are all of cr.
template <typename S>
std::array<S, 3> circleFrameCrossRatio(const Point<S>& p1, const Point<S>& p2, const Point<S>& p3) {
  // cr = A B^-1 C D^-1 = A B C D / (|B|^2 |D|^2) for A = -p1, B = p1 - p2, C = p2 - p3, D = p3
  // (B^-1 = -B / |B|^2 for imaginary B), as products (s, v) of imaginary quaternions.
  using std::sqrt;
  const Point<S> zero{S(0.0), S(0.0), S(0.0)};
  const Point<S> a = zero - p1, b = p1 - p2, c = p2 - p3;
  const S abReal = -dot(a, b), cdReal = -dot(c, p3);
  const Point<S> abVec = cross(a, b), cdVec = cross(c, p3);
  const S scale = reciprocal(dot(b, b) * dot(p3, p3));
  const S real = abReal * cdReal - dot(abVec, cdVec);
  const Point<S> crossed = cross(abVec, cdVec);
  Point<S> vec;
  for (int k = 0; k < 3; ++k) vec[k] = abReal * cdVec[k] + cdReal * abVec[k] + crossed[k];
  // Inverted about 0 the circle is a line through p1 / |p1|^2 and p2 / |p2|^2, parallel to t.
  const Point<S> normal = cross(p1, p2);
  const Point<S> tangent =
      scaled(p2, reciprocal(dot(p2, p2))) - scaled(p1, reciprocal(dot(p1, p1)));
  const S normalLength = sqrt(dot(normal, normal));
  const S inPlane = reciprocal(normalLength * sqrt(dot(tangent, tangent)));
  return {real * scale, dot(vec, normal) * (scale / normalLength),
          dot(vec, cross(normal, tangent)) * (scale * inPlane)};
}

// circleFrameCrossRatio of the points w[0..3], on the differences w_k - w_0 (k = 1, 2, 3) as the
// variables of a jet S (or plain doubles).
template <typename S>
std::array<S, 3> frameCrossRatioOf(const Vector3 (&w)[4]) {
  Point<S> p[3];
  for (int k = 0; k < 3; ++k) {
    const Vector3 d = w[k + 1] - w[0];
    for (int c = 0; c < 3; ++c) p[k][c] = variable<S>(3 * k + c, d[c]);
  }
  return circleFrameCrossRatio(p[0], p[1], p[2]);
}

// One Möbius map per circular polygon (ED): the cross-ratio cr of (v0, v1, v2, vm) for m >= 3
// keeps its three components in the frame of the circle through v0, v1, v2. On a concyclic
// quadruple the conjugated form cr u = u cr0 is useless: every u commutes with the real cr0,
// and its four rows have rank 3 on the circle but 4 off it, so the multiplier of the fourth is
// undetermined and its curvature made the end phase's Newton matrix indefinite. These rows keep
// rank 3 (3n - 9 for an n-gon, the codimension of its orbit) everywhere, with no conjugator.
class CircleCrossRatioConstraints final : public ResidualSet {
 public:
  struct Quadruple {
    Index v[4];
    Vector3 rest;  // circleFrameCrossRatio at rest
    bool pinned;   // all four positions fixed
  };
  CircleCrossRatioConstraints(std::vector<Quadruple> quadruples, SpaceNodes n)
      : quadruples_(std::move(quadruples)), n_(n) {}
  Index numBlocks() const override { return static_cast<Index>(quadruples_.size()); }
  int residualsPerBlock() const override { return 3; }
  int nodesPerBlock() const override { return 4; }
  void blockNodes(Index b, Index* nodes) const override {
    for (int c = 0; c < 4; ++c) nodes[c] = n_.w(quadruples_[b].v[c]);
  }
  void evaluate(Index b, const Vector& x, double* residual, double* jacobian) const override {
    const Quadruple& t = quadruples_[b];
    if (!jacobian) {
      putResiduals(t, frameCrossRatio<double>(t, x), residual);
      return;
    }
    const std::array<Jet<9, false>, 3> rows = frameCrossRatio<Jet<9, false>>(t, x);
    if (!putResiduals(t, rows, residual)) {
      std::fill(jacobian, jacobian + 3 * 12, 0.0);
      return;
    }
    for (int r = 0; r < 3; ++r) {
      const Eigen::Matrix<double, 12, 1> byVertex = differences().transpose() * rows[r].gradient;
      for (int c = 0; c < 12; ++c) jacobian[r * 12 + c] = byVertex[c];
    }
  }
  bool addCurvature(Index b, const Vector& x, const double* weights,
                    double* hessian) const override {
    const Quadruple& t = quadruples_[b];
    using Curved = Jet<9, true>;
    const std::array<Curved, 3> rows = frameCrossRatio<Curved>(t, x);
    if (withinRoundOff(t, rows)) return true;  // evaluate's zeros
    const Curved weighted = rows[0] * weights[0] + rows[1] * weights[1] + rows[2] * weights[2];
    const Eigen::Matrix<double, 12, 12> byVertex =
        differences().transpose() * weighted.hessian * differences();
    for (int r = 0; r < 12; ++r) {
      for (int c = 0; c < 12; ++c) hessian[r * 12 + c] += byVertex(r, c);
    }
    return true;
  }

 private:
  template <typename S>
  std::array<S, 3> frameCrossRatio(const Quadruple& t, const Vector& x) const {
    Vector3 w[4];
    for (int c = 0; c < 4; ++c) w[c] = pointAt(x, n_.wOffset(t.v[c]));
    return frameCrossRatioOf<S>(w);
  }
  // Four pins and no unknown: the targets meet the condition up to their round-off.
  template <typename S>
  static bool withinRoundOff(const Quadruple& t, const std::array<S, 3>& rows) {
    if (!t.pinned) return false;
    const double scale = kPinnedRoundOff * std::max(1.0, t.rest.norm());
    for (int r = 0; r < 3; ++r) {
      if (!(std::abs(valueOf(rows[r]) - t.rest[r]) <= scale)) return false;
    }
    return true;
  }
  // Writes rows - rest, or zeros where withinRoundOff (then returns false).
  template <typename S>
  static bool putResiduals(const Quadruple& t, const std::array<S, 3>& rows, double* residual) {
    const bool met = withinRoundOff(t, rows);
    for (int r = 0; r < 3; ++r) residual[r] = met ? 0.0 : valueOf(rows[r]) - t.rest[r];
    return !met;
  }
  // d (w_1 - w_0, w_2 - w_0, w_3 - w_0) / d (w_0, w_1, w_2, w_3).
  static const Eigen::Matrix<double, 9, 12>& differences() {
    static const Eigen::Matrix<double, 9, 12> map = [] {
      Eigen::Matrix<double, 9, 12> m = Eigen::Matrix<double, 9, 12>::Zero();
      for (int k = 0; k < 3; ++k) {
        m.block<3, 3>(3 * k, 0) = -Eigen::Matrix3d::Identity();
        m.block<3, 3>(3 * k, 3 * (k + 1)) = Eigen::Matrix3d::Identity();
      }
      return m;
    }();
    return map;
  }

  std::vector<Quadruple> quadruples_;
  SpaceNodes n_;
};

// A conjugator is fixed only up to the rotations that commute with its rest cross-ratio (all of
// them on a concyclic quadruple, which faces that are not circular can have too): off the
// constraints that direction is nearly null, and an undamped step turns u by O(1) there, which the
// line search then cuts to 1/32 or less.
constexpr double kConjugatorDamping = 1e-3;

// A face is circular when its rest cross-ratios from its frame corner are real to this fraction
// of their size (generated circular meshes are to 1e-15; coordinates read from a file to about
// 1e-7). The circle rows also fix the direction of vec cr in the frame, which a Möbius map
// other than a similarity turns: Möbius pins then leave residuals of this order, below the
// constraint tolerance (1e-10) only for real cross-ratios to 1e-12 or so.
constexpr double kConcyclicFace = 1e-12;
// The circle frame's normal is v1 - v0 cross v2 - v0 from the frame corner v0: the sine of its
// angle there is at least this (a regular 3000-gon's is 1e-3).
constexpr double kCircleFrameSine = 1e-3;

// The ED polygon conditions: conjugated cross-ratios for general faces, the circle frame's for
// circular ones.
struct PolygonConditions {
  std::vector<SpaceCrossRatioConstraints::Quadruple> conjugated;  // one conjugator each
  std::vector<CircleCrossRatioConstraints::Quadruple> circular;
  bool empty() const { return conjugated.empty() && circular.empty(); }
};

// The frame corner of a circular face f at rest (its corner with the widest angle to the next
// two, where the circle's frame is best conditioned), or -1 when f is not circular.
Index circleFrameCorner(const PolygonMesh& mesh, Index f, const std::vector<Vector3>& q) {
  const Index degree = mesh.faceDegree(f);
  auto corner = [&](Index s, Index k) { return mesh.faceVertex(f, (s + k) % degree); };
  Index best = -1;
  double widest = kCircleFrameSine;
  for (Index s = 0; s < degree; ++s) {
    const Vector3 p1 = q[corner(s, 1)] - q[corner(s, 0)], p2 = q[corner(s, 2)] - q[corner(s, 0)];
    const double sine = p1.cross(p2).norm() / (p1.norm() * p2.norm());
    if (sine >= widest) {
      widest = sine;
      best = s;
    }
  }
  if (best < 0) return -1;
  for (Index m = 3; m < degree; ++m) {
    Quaternion p[4];
    for (int c = 0; c < 4; ++c) p[c] = Quaternion::imaginary(q[corner(best, c < 3 ? c : m)]);
    const Quaternion cr = crossRatio(p[0], p[1], p[2], p[3]);
    if (!(cr.vec().norm() <= kConcyclicFace * cr.norm())) return -1;
  }
  return best;
}

// The conditions that make a face of degree n one Möbius image. For a general face the
// quadruples (v0, v1, v2, vm) for m >= 3 fix every vertex but one rotation about the circle
// through v0, v1, v2, which (v0, v1, v3, vm) for m >= 4 remove (3n - 10 independent conditions,
// some rows redundant). A circular face's orbit has codimension 3n - 9: the circle rows of the
// first kind alone, counted from its frame corner, with no row redundant.
PolygonConditions polygonConditions(const PolygonMesh& mesh, const std::vector<Vector3>& q,
                                    const VertexRoles& roles) {
  PolygonConditions conditions;
  auto conjugated = [&](Index f, Index third, Index m) {
    SpaceCrossRatioConstraints::Quadruple t;
    t.v[0] = mesh.faceVertex(f, 0);
    t.v[1] = mesh.faceVertex(f, 1);
    t.v[2] = mesh.faceVertex(f, third);
    t.v[3] = mesh.faceVertex(f, m);
    Quaternion p[4];
    for (int c = 0; c < 4; ++c) p[c] = Quaternion::imaginary(q[t.v[c]]);
    t.rest = crossRatio(p[0], p[1], p[2], p[3]);
    t.pinned = roles.fixedPositions(t.v);
    conditions.conjugated.push_back(t);
  };
  auto circular = [&](Index f, Index start, Index m) {
    CircleCrossRatioConstraints::Quadruple t;
    const Index degree = mesh.faceDegree(f);
    Vector3 w[4];
    for (int c = 0; c < 4; ++c) {
      t.v[c] = mesh.faceVertex(f, (start + (c < 3 ? c : m)) % degree);
      w[c] = q[t.v[c]];
    }
    const std::array<double, 3> rest = frameCrossRatioOf<double>(w);
    t.rest = Vector3(rest[0], rest[1], rest[2]);
    t.pinned = roles.fixedPositions(t.v);
    conditions.circular.push_back(t);
  };
  for (Index f = 0; f < mesh.numFaces(); ++f) {
    if (!constrainedPolygon(mesh, f, roles)) continue;
    const Index degree = mesh.faceDegree(f);
    const Index start = circleFrameCorner(mesh, f, q);
    if (start >= 0) {
      for (Index m = 3; m < degree; ++m) circular(f, start, m);
      continue;
    }
    for (Index m = 3; m < degree; ++m) conjugated(f, 2, m);
    for (Index m = 4; m < degree; ++m) conjugated(f, 3, m);
  }
  return conditions;
}

// Sets every conjugator to the unit u nearest to solving cr u = u cr0 for the current positions
// (the least eigenvector of K^T K, K = L(cr) - R(cr0)), signed like the old one, so a solve from
// a start shape or after moved targets begins with the best conjugators for its positions.
void alignConjugators(const std::vector<SpaceCrossRatioConstraints::Quadruple>& quadruples,
                      SpaceNodes n, Vector& x) {
  for (size_t t = 0; t < quadruples.size(); ++t) {
    const SpaceCrossRatioConstraints::Quadruple& quadruple = quadruples[t];
    Quaternion p[4];
    for (int c = 0; c < 4; ++c) p[c] = Quaternion::imaginary(pointAt(x, n.wOffset(quadruple.v[c])));
    const Quaternion cr = crossRatio(p[0], p[1], p[2], p[3]);
    if (!std::isfinite(cr.squaredNorm())) continue;
    const Eigen::Matrix4d k = cr.leftMatrix() - quadruple.rest.rightMatrix();
    const Eigen::SelfAdjointEigenSolver<Eigen::Matrix4d> eigen(k.transpose() * k);
    Vector4 u = eigen.eigenvectors().col(0);
    const Index offset = n.uOffset(static_cast<Index>(t));
    if (u.dot(x.segment<4>(offset)) < 0.0) u = -u;
    x.segment<4>(offset) = u;
  }
}

// `numQuadruples`: the conjugated polygon quadruples' count (ED), one conjugator each.
SpaceNodes spaceNodes(const PolygonMesh& mesh, SpaceSystem system, size_t numQuadruples) {
  const bool cv = system == SpaceSystem::CornerVariables;
  return {cv ? mesh.numHalfedges() : mesh.numVertices(), mesh.numVertices(),
          static_cast<Index>(numQuadruples)};
}

// Soft pins: sqrt(weight) (w_v - target_v).
class SpaceSoftPins final : public ResidualSet {
 public:
  struct Pull {
    Index vertex;
    double root;  // sqrt of the scaled weight
  };
  // `targets` is read at every evaluation, so a persistent solve can move the soft targets.
  SpaceSoftPins(std::vector<Pull> pulls, const std::vector<Vector3>& targets, SpaceNodes n)
      : pulls_(std::move(pulls)), targets_(targets), n_(n) {}
  Index numBlocks() const override { return static_cast<Index>(pulls_.size()); }
  int residualsPerBlock() const override { return 3; }
  int nodesPerBlock() const override { return 1; }
  void blockNodes(Index b, Index* nodes) const override { nodes[0] = n_.w(pulls_[b].vertex); }
  void evaluate(Index b, const Vector& x, double* residual, double* jacobian) const override {
    const Pull& p = pulls_[b];
    const Vector3 r = p.root * (pointAt(x, n_.wOffset(p.vertex)) - targets_[p.vertex]);
    residual[0] = r.x();
    residual[1] = r.y();
    residual[2] = r.z();
    if (!jacobian) return;
    for (int n = 0; n < 9; ++n) jacobian[n] = (n % 4 == 0) ? p.root : 0.0;
  }
  // Linear: no curvature.
  bool addCurvature(Index, const Vector&, const double*, double*) const override { return true; }

 private:
  std::vector<Pull> pulls_;
  const std::vector<Vector3>& targets_;
  SpaceNodes n_;
};

// The corner (half-edge) of vertex v in the face of half-edge h's face, found around the face.
Index cornerOf(const PolygonMesh& mesh, Index faceHalfedge, Index v) {
  Index h = faceHalfedge;
  do {
    if (mesh.tail(h) == v) return h;
    h = mesh.next(h);
  } while (h != faceHalfedge);
  return -1;
}

// Diagonal shift of pinnedPairScales' normal equations (their diagonal counts pairs, >= 1).
constexpr double kSigmaShift = 1e-10;

// CV: compatibility of every vertex pair of each face not frozen, face by face; fully pinned
// polygons of degree 4 or more are listed in `pinnedPolygons` and marked in their blocks.
std::vector<EdgeMapBlock> compatibilityBlocks(const PolygonMesh& mesh, const VertexRoles& roles,
                                              std::vector<std::vector<Index>>* pinnedPolygons) {
  std::vector<EdgeMapBlock> blocks;
  for (Index f = 0; f < mesh.numFaces(); ++f) {
    if (faceFrozen(mesh, f, roles)) continue;
    const Index first = mesh.faces().offsets[f];
    const Index degree = mesh.faceDegree(f);
    std::vector<Index> corners(degree);
    for (Index c = 0; c < degree; ++c) corners[c] = mesh.faceVertex(f, c);
    Index polygon = -1;
    if (degree >= 4 && roles.fixedPositions(corners)) {
      polygon = static_cast<Index>(pinnedPolygons->size());
      pinnedPolygons->push_back(std::move(corners));
    }
    for (Index a = 0; a < degree; ++a) {
      for (Index b = a + 1; b < degree; ++b) {
        blocks.push_back({first + a, first + b, mesh.faceVertex(f, a), mesh.faceVertex(f, b),
                          polygon, static_cast<int>(a), static_cast<int>(b)});
      }
    }
  }
  return blocks;
}

SpaceSystem chooseSystem(const PolygonMesh& mesh, SpaceSystem requested) {
  if (requested != SpaceSystem::Auto) return requested;
  return mesh.isTriangleMesh() ? SpaceSystem::EdgeDeviation : SpaceSystem::CornerVariables;
}

}  // namespace

std::vector<Index> exactShapedEdges(const std::vector<VertexPair>& pairs,
                                    const std::vector<Vector3>& q, const VertexRoles& roles,
                                    const std::vector<Vector3>& targets) {
  std::function<double(size_t)> value;  // none without targets: every condition stays
  if (targets.size() == q.size()) {
    value = [&](size_t p) {
      const Index i = pairs[p].i, k = pairs[p].k;
      return std::log((targets[k] - targets[i]).norm() / (q[k] - q[i]).norm());
    };
  }
  return keptPinnedConditions(pairs, roles, value, 0.0, kPinnedRoundOff);
}

PinnedTrianglePairs pinnedTrianglePairs(const PolygonMesh& mesh, const VertexRoles& roles) {
  std::vector<std::vector<Index>> polygons;
  const std::vector<EdgeMapBlock> blocks = compatibilityBlocks(mesh, roles, &polygons);
  PinnedTrianglePairs pairs;
  pairs.numBlocks = blocks.size();
  pairs.numVertices = mesh.numVertices();
  auto counted = [&](Index v) { return roles.pinned[v] && !roles.frozen[v]; };
  for (size_t b = 0; b < blocks.size(); ++b) {
    const EdgeMapBlock& m = blocks[b];
    if (!counted(m.i) || !counted(m.k) || mesh.faceDegree(mesh.halfedgeFace(m.a)) != 3) continue;
    pairs.blocks.push_back(b);
    pairs.vertices.push_back({m.i, m.k});
  }
  return pairs;
}

std::vector<double> pinnedPairScales(const PinnedTrianglePairs& pairs,
                                     const std::vector<Vector3>& q,
                                     const std::vector<Vector3>& targets) {
  std::vector<double> scales(pairs.numBlocks, 1.0);
  if (targets.size() != q.size()) return scales;
  std::vector<Index> column(pairs.numVertices, -1);
  Index unknowns = 0;
  std::vector<size_t> rows;  // into pairs
  std::vector<double> ratios;
  for (size_t p = 0; p < pairs.blocks.size(); ++p) {
    const Index i = pairs.vertices[p].i, k = pairs.vertices[p].k;
    // Two pins on one point are no rounding to fit (the solve reports them).
    const double ratio = std::log((targets[k] - targets[i]).norm() / (q[k] - q[i]).norm());
    if (!std::isfinite(ratio)) continue;
    for (Index v : {i, k}) {
      if (column[v] < 0) column[v] = unknowns++;
    }
    rows.push_back(p);
    ratios.push_back(ratio);
  }
  if (rows.empty()) return scales;
  std::vector<Eigen::Triplet<double>> entries;
  const Vector logRatio =
      Eigen::Map<const Vector>(ratios.data(), static_cast<Index>(ratios.size()));
  std::vector<Index> component(unknowns);
  std::iota(component.begin(), component.end(), Index{0});
  auto root = [&](Index c) {
    while (component[c] != c) c = component[c] = component[component[c]];
    return c;
  };
  for (size_t r = 0; r < rows.size(); ++r) {
    const VertexPair& pair = pairs.vertices[rows[r]];
    entries.emplace_back(static_cast<int>(r), static_cast<int>(column[pair.i]), 1.0);
    entries.emplace_back(static_cast<int>(r), static_cast<int>(column[pair.k]), 1.0);
    component[root(column[pair.i])] = root(column[pair.k]);
  }
  SparseMatrix incidence(static_cast<Index>(rows.size()), unknowns);
  incidence.setFromTriplets(entries.begin(), entries.end());
  // Clusters without an odd loop leave sigma free along +-1; the shift fixes it and the
  // refinement steps remove its bias from the fit.
  SparseMatrix normal = incidence.transpose() * incidence;
  for (Index j = 0; j < unknowns; ++j) normal.coeffRef(j, j) += kSigmaShift;
  const Eigen::SimplicialLDLT<SparseMatrix> factor(normal);
  if (factor.info() != Eigen::Success) return scales;
  Vector sigma = Vector::Zero(unknowns);
  Vector misfit = logRatio;
  for (int step = 0; step < 3; ++step) {
    sigma += factor.solve(incidence.transpose() * misfit);
    misfit = logRatio - incidence * sigma;
  }
  // Per cluster: rounding is fitted away, a real contradiction stays for the solve to report.
  std::vector<double> worst(unknowns, 0.0);
  for (size_t r = 0; r < rows.size(); ++r) {
    const Index c = root(column[pairs.vertices[rows[r]].i]);
    const double size = std::abs(misfit[static_cast<Index>(r)]);
    if (!(size <= worst[c])) worst[c] = size;  // NaN too
  }
  for (size_t r = 0; r < rows.size(); ++r) {
    if (worst[root(column[pairs.vertices[rows[r]].i])] <= kPinnedRoundOff) {
      scales[pairs.blocks[rows[r]]] = std::exp(-misfit[static_cast<Index>(r)]);
    }
  }
  return scales;
}

LeastSquaresProblem makeSpaceProblem(const PolygonMesh& mesh, const std::vector<Vector3>& q,
                                     const VertexRoles& roles, SpaceSystem system,
                                     DeformMode exactMode, double alphaInversion,
                                     const std::vector<Vector3>& targets, bool polygonFaces,
                                     const std::vector<double>* pinnedPairScales) {
  const Index V = mesh.numVertices();
  const bool cv = system == SpaceSystem::CornerVariables;
  const std::vector<VertexPair> pairs = activePairs(mesh, roles);
  const bool edDeviations = !cv && exactMode == DeformMode::MetricConformal;
  PolygonConditions polygons;
  if (!cv && polygonFaces) polygons = polygonConditions(mesh, q, roles);
  const SpaceNodes nodes = spaceNodes(mesh, system, polygons.conjugated.size());
  LeastSquaresProblem problem;
  std::vector<SpaceSoftPins::Pull> pulls;
  for (Index v = 0; v < static_cast<Index>(roles.softWeight.size()); ++v) {
    if (roles.softWeight[v] > 0.0 && !roles.fixedPosition(v)) {
      pulls.push_back({v, std::sqrt(roles.softWeight[v])});
    }
  }
  if (!pulls.empty()) {
    problem.energies.push_back(std::make_unique<SpaceSoftPins>(std::move(pulls), targets, nodes));
  }
  problem.layout.addNodes(nodes.numReciprocals, 4);
  problem.layout.addNodes(V, 3);
  // Conjugators stay in the sparse factorisation: on a concyclic quadruple any unit u fits,
  // and the Schur complement of that (beta-regularised) singular block loses the step.
  const Index firstConjugator = problem.layout.addNodes(nodes.numConjugators, 4);
  for (Index t = 0; t < nodes.numConjugators; ++t) {
    problem.layout.damp(firstConjugator + t, kConjugatorDamping);
  }
  if (edDeviations) {
    // A deviation meets only its edge's unknowns (its block is |W|^2 I): the solver eliminates it.
    const Index first = problem.layout.addNodes(static_cast<Index>(pairs.size()), 4);
    for (Index p = 0; p < static_cast<Index>(pairs.size()); ++p) {
      problem.layout.eliminate(first + p);
    }
  }
  for (Index v = 0; v < V; ++v) {
    if (roles.fixedPosition(v)) problem.layout.fix(nodes.w(v));
    if (!cv && roles.frozen[v]) problem.layout.fix(nodes.reciprocal(v));
  }

  if (!cv) {
    std::vector<EdgeMapBlock> maps;
    std::vector<std::pair<Index, Index>> inversion;
    for (const VertexPair& p : pairs) {
      maps.push_back({p.i, p.k, p.i, p.k});
      inversion.emplace_back(p.i, p.k);
    }
    if (edDeviations) {
      problem.constraints.push_back(std::make_unique<SpaceDeviationConstraints>(pairs, q, nodes));
      problem.constraints.push_back(std::make_unique<UnitQuaternionConstraints>(
          exactShapedEdges(pairs, q, roles, targets), nodes.e(0), nodes.eOffset(0)));
    }
    if (!polygons.circular.empty()) {
      problem.constraints.push_back(
          std::make_unique<CircleCrossRatioConstraints>(std::move(polygons.circular), nodes));
    }
    if (!polygons.conjugated.empty()) {
      problem.constraints.push_back(
          std::make_unique<SpaceCrossRatioConstraints>(std::move(polygons.conjugated), nodes));
      std::vector<Index> conjugators(nodes.numConjugators);
      std::iota(conjugators.begin(), conjugators.end(), Index{0});
      problem.constraints.push_back(std::make_unique<UnitQuaternionConstraints>(
          std::move(conjugators), nodes.u(0), nodes.uOffset(0)));
    }
    problem.energies.push_back(
        std::make_unique<EdgeMapResiduals>(std::move(maps), q, nodes, false));
    // As in the plane, the exact stage refines AMAP with the AMAP energy alone.
    if (alphaInversion > 0.0 && !edDeviations) {
      problem.energies.push_back(
          std::make_unique<ReciprocalDifferences>(std::move(inversion), alphaInversion, nodes));
    }
    return problem;
  }

  // CV: corners of frozen vertices keep X = 1; compatibility of every vertex pair of a face.
  for (Index h = 0; h < mesh.numHalfedges(); ++h) {
    if (roles.frozen[mesh.tail(h)]) problem.layout.fix(nodes.reciprocal(h));
  }
  std::vector<std::vector<Index>> pinnedPolygons;
  std::vector<EdgeMapBlock> compatibility = compatibilityBlocks(mesh, roles, &pinnedPolygons);
  std::vector<std::pair<Index, Index>> inversion, neighbours;
  for (Index f = 0; f < mesh.numFaces(); ++f) {
    if (faceFrozen(mesh, f, roles)) continue;
    const Index first = mesh.faces().offsets[f];
    const Index degree = mesh.faceDegree(f);
    for (Index a = 0; a < degree; ++a) inversion.emplace_back(first + a, first + (a + 1) % degree);
  }
  for (const Flap& flap : mesh.interiorFlaps()) {
    const Index hf = cornerOf(mesh, mesh.faces().offsets[flap.f], flap.i);
    const Index hg = cornerOf(mesh, mesh.faces().offsets[flap.g], flap.i);
    const Index kf = cornerOf(mesh, mesh.faces().offsets[flap.f], flap.k);
    const Index kg = cornerOf(mesh, mesh.faces().offsets[flap.g], flap.k);
    if (!roles.frozen[flap.i]) neighbours.emplace_back(hf, hg);
    if (!roles.frozen[flap.k]) neighbours.emplace_back(kf, kg);
  }
  const bool scaled = exactMode == DeformMode::MetricConformal && pinnedPairScales &&
                      pinnedPairScales->size() == compatibility.size();
  problem.constraints.push_back(std::make_unique<EdgeMapResiduals>(
      std::move(compatibility), q, nodes, true, std::move(pinnedPolygons),
      scaled ? pinnedPairScales : nullptr));
  if (exactMode == DeformMode::MetricConformal) {
    problem.constraints.push_back(std::make_unique<EqualModulusConstraints>(neighbours, nodes));
  }
  problem.energies.push_back(std::make_unique<ReciprocalDifferences>(neighbours, 1.0, nodes));
  if (alphaInversion > 0.0) {
    problem.energies.push_back(
        std::make_unique<ReciprocalDifferences>(std::move(inversion), alphaInversion, nodes));
  }
  return problem;
}

namespace {

// CV's SQP energy weight (GaussNewtonOptions::kktWeightRatio; MC, and AMAP on triangles): at the
// default 1e-4 every step ran the conjugate gradients' cap on its multipliers (compatibility's
// weakly determined directions) and converged linearly, cow_twist in 47 iterations against the
// path's 21; at 1e-6 16 (bench/RESULTS.md).
constexpr double kCornerKktWeightRatio = 1e-6;

// The space solve kept between calls (see PlanarSession). CV solves AMAP and MC in one go
// (compatibility is a hard constraint either way); ED runs AMAP first and then exact MC from
// it, as in the plane.
class SpaceSession final : public SolveSession {
 public:
  SpaceSession(const PolygonMesh& mesh, std::vector<Vector3> q, VertexRoles roles,
               const DeformOptions& options, double alphaInversion,
               const std::vector<Vector3>& targets, const std::vector<Vector3>& start)
      : mesh_(mesh),
        q_(std::move(q)),
        roles_(std::move(roles)),
        mode_(options.mode),
        alphaInversion_(alphaInversion),
        system_(chooseSystem(mesh, options.system)),
        polygonConditions_(system_ == SpaceSystem::CornerVariables
                               ? PolygonConditions()
                               : polygonConditions(mesh, q_, roles_)),
        nodes_(spaceNodes(mesh, system_, polygonConditions_.conjugated.size())),
        targets_(targets),
        pinnedPairs_(system_ == SpaceSystem::CornerVariables && mode_ == DeformMode::MetricConformal
                         ? pinnedTrianglePairs(mesh, roles_)
                         : PinnedTrianglePairs{}),
        pinnedPairScales_(pinnedPairScales(pinnedPairs_, q_, targets_)),
        first_(makeSpaceProblem(mesh, q_, roles_, system_,
                                system_ == SpaceSystem::CornerVariables ? mode_ : DeformMode::Amap,
                                alphaInversion, targets_, true, &pinnedPairScales_)),
        firstSolver_(first_, solverOptions(options, options.maxIterations)),
        start_(start),
        relaxedNodes_(spaceNodes(mesh, SpaceSystem::EdgeDeviation, 0)) {
    // Faces that move: a small region of a big mesh previews as cheaply as a small mesh.
    polygons_ = constrainedPolygons(mesh, roles_);
    relaxedStart_ = startsRelaxed();
    startCold();
  }

  void setTargets(const std::vector<Vector3>& targets) override {
    // Other targets start the stages afresh; the same ones continue where the last call stopped.
    const bool same = targets == targets_;
    stages_.setTargets(same);
    conjugatorsStale_ = conjugatorsStale_ || !same;
    targets_ = targets;
    if (!same) pinnedPairScales_ = pinnedPairScales(pinnedPairs_, q_, targets_);
    for (Index v = 0; v < mesh_.numVertices(); ++v) {
      if (roles_.fixedPosition(v)) x_.segment<3>(nodes_.wOffset(v)) = targets_[v];
    }
  }

  StagedSolve solve(const DeformOptions& options, int iterations, bool exact, bool chord,
                    bool releaseFirst, PreviewProblem preview,
                    const ProgressCallback& progress) override {
    if (chord && previewsRelaxed(preview))
      return solveRelaxedPreview(options, iterations, progress);
    if (previewAhead_) takeOverPreview();
    // Drag Pins' confirm, also after a slice solved ahead (which took the preview over and
    // kept it for the moves that could follow).
    if (releaseFirst) releasePreview();
    StagedSolve result;
    const bool exactStage =
        system_ == SpaceSystem::EdgeDeviation && mode_ == DeformMode::MetricConformal && exact;
    // A budget that ended in the exact stage: go on with it, the first stage is done; one that
    // ended as the first stage converged: start the exact stage.
    const bool resumeExact = stages_.resumesExact(exactStage);
    if (!resumeExact && !stages_.startsExact(exactStage)) {
      SolveReport relaxed;
      if (relaxedStart_) {
        // Polygons, first solve: their constraints (ED's cross-ratios, CV's compatibility) start
        // from the unconstrained AMAP over the extended edges (the faces nearly Möbius already, a
        // Möbius image exactly), not from the rest shape with the pins moved, where they fail by
        // the size of the pin moves.
        relaxed = solveRelaxed(options, iterations, progress);
        if (relaxed.converged) relaxedStart_ = false;
      }
      // Before the first stage starts from new positions, not between the calls of one run:
      // that would change its iterate under it.
      if (conjugatorsStale_ && !relaxedStart_) {
        alignConjugators(polygonConditions_.conjugated, nodes_, x_);
        conjugatorsStale_ = false;
      }
      const int remaining = iterations - relaxed.iterations;
      if (relaxedStart_ || remaining <= 0 || relaxed.cancelled) {
        // The relaxed start was cancelled or took the budget: its figures, the polygon
        // constraints still to meet; the next call goes on with it, so a budgeted first solve
        // ends where an unbudgeted one does.
        result.first = relaxed;
        result.first.converged = false;
        // With conjugators fitted to these positions (as the polygons' stage will start): the
        // ones in x_ date from before the pins moved, and their error would grow with the drag.
        Vector fitted = x_;
        alignConjugators(polygonConditions_.conjugated, nodes_, fitted);
        result.first.maxConstraintError = firstSolver_.evaluate(fitted).constraintLInf;
        result.cancelled = relaxed.cancelled;
        stages_.firstStageEnded(false);
        positions_ = x_;
        return result;
      }
      firstSolver_.options().maxIterations = remaining;
      // Without constraints (ED on triangle meshes) chord steps reach the AMAP minimiser (to the
      // step tolerance) at about half the cost; constraints (CV's compatibility, ED's polygon
      // cross-ratios) and a falling alpha suit them only for the small moves of a drag.
      firstSolver_.options().chordSteps = chord || first_.constraints.empty();
      firstSolver_.options().chordKrylovIterations = chord ? kPreviewKrylovIterations : 0;
      firstSolver_.options().chordSubspaceSize = chord ? kPreviewSubspaceSize : 0;
      // Rounded factors for the unconstrained previews' chord steps only: with CV's constraints
      // beast's rounded chord steps wandered and refactorised 3x as often (bench/RESULTS.md).
      // Conjugate gradients read the rounded factor in every preview: only they use a factor
      // once a plain chord step on it failed (beast's CG updates 1.3 s -> 0.85 s).
      firstSolver_.options().singlePrecisionChords = chord && first_.constraints.empty();
      firstSolver_.options().singlePrecisionKrylov = chord;
      firstSolver_.options().trackingAlphaFloor = chord ? tracking_.floor(firstSolver_) : 0.0;
      // CV MC has no stage after this one: it ends at the constrained minimiser here, and so does
      // CV AMAP where the faces that move are all triangles (spot 20 -> 14 iterations, cow and
      // cheburashka 19 -> 13, closing warm and scale gaps to round-off). With polygons its
      // curved matrices did not factorise and the phase gave up (circular quad band 29 -> 51,
      // beast 32 -> 41, from before the relaxed start): there it ends where the path does.
      firstSolver_.options().kktEndPoint = system_ == SpaceSystem::CornerVariables && exact &&
                                           options.endAtConstrainedMinimiser &&
                                           (mode_ == DeformMode::MetricConformal || polygons_ == 0);
      firstSolver_.options().kktWeightRatio = kCornerKktWeightRatio;
      // Not a run from before the cold start that a relaxed start's budgets kept continuing.
      result.first = firstSolver_.solve(x_, offsetProgress(progress, relaxed.iterations),
                                        stages_.continuing() && solved_);
      solved_ = true;
      if (relaxed.iterations > 0) result.first = chained(relaxed, result.first);
      stages_.firstStageEnded(result.first.converged);
      result.converged = result.first.converged;
      result.cancelled = result.first.cancelled;
      positions_ = x_;
    }
    // Without the exact stage (a preview) the result reports the AMAP stage.
    if (!exactStage) return result;
    if (result.cancelled) {
      result.converged = false;  // the exact stage is still to run
      return result;
    }
    // As in the plane: other pinned edges keeping their condition need a new problem. The pairs
    // depend on the roles alone: found once, at the first exact stage.
    if (exactPairs_.empty()) exactPairs_ = activePairs(mesh_, roles_);
    std::vector<Index> shaped = system_ != SpaceSystem::CornerVariables
                                    ? exactShapedEdges(exactPairs_, q_, roles_, targets_)
                                    : std::vector<Index>{};
    if (!exact_ || shaped != shapedEdges_) {
      shapedEdges_ = std::move(shaped);
      exactProblem_ =
          makeSpaceProblem(mesh_, q_, roles_, system_, mode_, alphaInversion_, targets_);
      exact_ = std::make_unique<ConstrainedGaussNewton>(
          exactProblem_, exactSolverOptions(options, options.maxIterations, polygons_ > 0));
    }
    if (resumeExact) {
      stages_.solveExact(*exact_, stages_.exactIterate(), iterations, 0, true, progress, result);
      positions_ = stages_.exactIterate().head(x_.size());
      return result;
    }
    Vector xe(exactProblem_.layout.numVariables());
    xe.head(x_.size()) = x_;
    for (size_t p = 0; p < exactPairs_.size(); ++p) {
      const Index i = exactPairs_[p].i, k = exactPairs_[p].k;
      const Quaternion image = quaternionAt(x_, nodes_.reciprocalOffset(i)).conj() *
                               Quaternion::imaginary(q_[k] - q_[i]) *
                               quaternionAt(x_, nodes_.reciprocalOffset(k));
      const Quaternion W =
          Quaternion::imaginary(pointAt(x_, nodes_.wOffset(k)) - pointAt(x_, nodes_.wOffset(i)));
      // e W = image, so e = image W^-1; a collapsed edge starts from e = 1.
      const Quaternion e = W.squaredNorm() > 0.0 ? image * W.inverse() : Quaternion::identity();
      xe.segment<4>(nodes_.eOffset(static_cast<Index>(p))) = e.coeffs();
    }
    result.converged = false;
    if (iterations - result.first.iterations <= 0) return result;
    // The exact stage starts: the first stage is done until new targets restart it.
    if (releaseFirst) firstSolver_.releaseFactorization();
    stages_.solveExact(*exact_, std::move(xe), iterations - result.first.iterations,
                       result.first.iterations, false, progress, result);
    positions_ = stages_.exactIterate().head(x_.size());
    return result;
  }

  // Cold solves where polygons move begin with the unconstrained ED AMAP over the extended edges
  // (solveRelaxed). A start shape is the caller's guess: the relaxed start would throw it away.
  // CV too: from the rest shape with the pins moved, its path ended on a circular quad band
  // pulled by a Möbius map at energy 2.9, 0.31 of the size from the map, which the relaxed
  // start reaches exactly (bench/RESULTS.md).
  bool startsRelaxed() const { return polygons_ > 0 && start_.empty(); }

  // The unconstrained ED AMAP (no polygon cross-ratios) from x_'s reciprocals and positions,
  // which lead x_ (ED's conjugators follow them; CV's corners take their vertex's reciprocal).
  // Kept until it converges, so budgets that end inside it resume it (its factorisation and
  // chord state too), as one call would have gone on.
  SolveReport solveRelaxed(const DeformOptions& options, int iterations,
                           const ProgressCallback& progress) {
    const bool resume = relaxedSolver_ != nullptr;
    if (!resume) {
      relaxed_ = std::make_unique<LeastSquaresProblem>(
          makeSpaceProblem(mesh_, q_, roles_, SpaceSystem::EdgeDeviation, DeformMode::Amap,
                           alphaInversion_, targets_, false));
      GaussNewtonOptions gn = solverOptions(options, iterations);
      gn.chordSteps = true;
      relaxedSolver_ = std::make_unique<ConstrainedGaussNewton>(*relaxed_, gn);
    }
    relaxedSolver_->options().maxIterations = iterations;
    // Resumed from its own iterate: CV's corners give a vertex's reciprocal back only to
    // round-off (a mean of 3 equal doubles is not always that double).
    if (!resume) relaxedX_ = relaxedIterate(x_, false);
    for (Index v = 0; v < mesh_.numVertices(); ++v) {
      if (roles_.fixedPosition(v)) relaxedX_.segment<3>(relaxedNodes_.wOffset(v)) = targets_[v];
    }
    const SolveReport report = relaxedSolver_->solve(relaxedX_, progress, resume);
    const bool cv = system_ == SpaceSystem::CornerVariables;
    for (Index v = 0; v < mesh_.numVertices(); ++v) {
      x_.segment<3>(nodes_.wOffset(v)) = pointAt(relaxedX_, relaxedNodes_.wOffset(v));
    }
    for (Index r = 0; r < nodes_.numReciprocals; ++r) {
      const Index v = cv ? mesh_.tail(r) : r;
      x_.segment<4>(nodes_.reciprocalOffset(r)) =
          relaxedX_.segment<4>(relaxedNodes_.reciprocalOffset(v));
    }
    if (report.converged) {
      relaxedSolver_.reset();
      relaxed_.reset();
      relaxedX_ = Vector();
    }
    return report;
  }

  // `from` (in this session's layout) in the relaxed problem's: the positions (the callers put
  // the fixed ones at their targets) and a vertex's reciprocal the mean of its corners' (the
  // identity where `identity` or the vertex is frozen).
  Vector relaxedIterate(const Vector& from, bool identity) const {
    const Index V = mesh_.numVertices();
    Eigen::Matrix<double, 4, Eigen::Dynamic> y =
        Eigen::Matrix<double, 4, Eigen::Dynamic>::Zero(4, V);
    std::vector<Index> corners(V, 0);
    for (Index r = 0; r < nodes_.numReciprocals; ++r) {
      const Index v = system_ == SpaceSystem::CornerVariables ? mesh_.tail(r) : r;
      y.col(v) += from.segment<4>(nodes_.reciprocalOffset(r));
      ++corners[v];
    }
    Vector relaxed = Vector::Zero(relaxedNodes_.wOffset(V));
    for (Index v = 0; v < V; ++v) {
      relaxed.segment<3>(relaxedNodes_.wOffset(v)) = pointAt(from, nodes_.wOffset(v));
      relaxed.segment<4>(relaxedNodes_.reciprocalOffset(v)) =
          identity || roles_.frozen[v] || corners[v] == 0
              ? Quaternion::identity().coeffs()
              : Vector4(y.col(v) / static_cast<double>(corners[v]));
    }
    return relaxed;
  }

  std::vector<Vector3> positions() const override {
    std::vector<Vector3> p(mesh_.numVertices());
    for (Index v = 0; v < mesh_.numVertices(); ++v) {
      p[v] = previewAhead_ ? pointAt(previewX_, relaxedNodes_.wOffset(v))
                           : pointAt(positions_, nodes_.wOffset(v));
    }
    return p;
  }
  SpaceSystem system() const override { return system_; }
  bool relaxesPreviews(PreviewProblem preview) const override { return previewsRelaxed(preview); }

 private:
  bool previewsRelaxed(PreviewProblem preview) const {
    if (polygons_ == 0) return false;
    if (preview == PreviewProblem::Auto) return polygons_ >= kRelaxedPreviewPolygons;
    return preview == PreviewProblem::Relaxed;
  }

  // A relaxed preview (PreviewProblem::Relaxed): ED AMAP over the extended edges on its own
  // iterate, which starts from the shape of the last solve and then follows the drag.
  StagedSolve solveRelaxedPreview(const DeformOptions& options, int iterations,
                                  const ProgressCallback& progress) {
    if (!previewSolver_) {
      previewProblem_ = std::make_unique<LeastSquaresProblem>(
          makeSpaceProblem(mesh_, q_, roles_, SpaceSystem::EdgeDeviation, DeformMode::Amap,
                           alphaInversion_, targets_, false));
      previewSolver_ = std::make_unique<ConstrainedGaussNewton>(
          *previewProblem_, solverOptions(options, options.maxIterations));
      // From the last solve's positions and reciprocals (a vertex takes the mean of its
      // corners'), or from the identity before any: reciprocals fitted to the rest shape
      // with the pins moved start the relaxed solve far off (a Möbius image of a quad band:
      // 200 iterations short of it, against 29 from the identity).
      previewX_ = relaxedIterate(positions_, !solved_);
      previewTargets_.clear();
    }
    for (Index v = 0; v < mesh_.numVertices(); ++v) {
      if (roles_.fixedPosition(v)) previewX_.segment<3>(relaxedNodes_.wOffset(v)) = targets_[v];
    }
    // As the previews of triangle meshes (no constraints): chord steps on the rounded factor,
    // conjugate gradients and earlier solves' span where a plain chord step fails.
    GaussNewtonOptions& gn = previewSolver_->options();
    gn.maxIterations = iterations;
    gn.chordSteps = true;
    gn.chordKrylovIterations = kPreviewKrylovIterations;
    gn.chordSubspaceSize = kPreviewSubspaceSize;
    gn.singlePrecisionChords = true;
    gn.singlePrecisionKrylov = true;
    const bool continuing = targets_ == previewTargets_;
    previewTargets_ = targets_;
    StagedSolve result;
    result.first = previewSolver_->solve(previewX_, progress, continuing);
    result.converged = result.first.converged;
    result.cancelled = result.first.cancelled;
    result.relaxedPreview = true;
    previewAhead_ = true;
    return result;
  }

  // The iterate a cold solve with the current targets starts from: the start shape (else the
  // rest) with the fixed positions at their targets, reciprocals from the identity or fitted to
  // the start shape (a corner takes its vertex's), conjugators from the identity.
  void startCold() {
    const Index V = mesh_.numVertices();
    const bool cv = system_ == SpaceSystem::CornerVariables;
    x_ = Vector::Zero(first_.layout.numVariables());
    std::vector<Vector3> initial(V);
    for (Index v = 0; v < V; ++v) {
      initial[v] = roles_.fixedPosition(v) ? targets_[v] : (start_.empty() ? q_[v] : start_[v]);
      x_.segment<3>(nodes_.wOffset(v)) = initial[v];
    }
    std::vector<Quaternion> y(V, Quaternion::identity());
    if (!start_.empty()) y = spaceReciprocalsFromShape(mesh_, q_, initial);
    for (Index r = 0; r < nodes_.numReciprocals; ++r) {
      const Index v = cv ? mesh_.tail(r) : r;
      const Quaternion yv = roles_.frozen[v] ? Quaternion::identity() : y[v];
      x_.segment<4>(nodes_.reciprocalOffset(r)) = yv.coeffs();
    }
    for (Index t = 0; t < nodes_.numConjugators; ++t) {
      x_.segment<4>(nodes_.uOffset(t)) = Quaternion::identity().coeffs();
    }
    positions_ = x_;
  }

  // The relaxed previews' problem and factorisation go; the next preview builds them afresh
  // from the last solve's shape.
  void releasePreview() {
    previewSolver_.reset();
    previewProblem_.reset();
  }

  // After relaxed previews the mode's problem starts where a cold solve starts, so it ends
  // there too: from the preview's shape beast's release lay 1.5e-8 of the size from the cold
  // solve and took as long (bench/RESULTS.md). The preview keeps its own iterate and
  // factorisation for later previews.
  void takeOverPreview() {
    startCold();
    stages_ = StageProgress();
    conjugatorsStale_ = true;
    relaxedStart_ = startsRelaxed();
    relaxedSolver_.reset();
    relaxed_.reset();
    tracking_ = PreviewTracking();
    solved_ = false;
    previewAhead_ = false;
  }

  const PolygonMesh& mesh_;
  std::vector<Vector3> q_;
  VertexRoles roles_;
  DeformMode mode_;
  double alphaInversion_;
  SpaceSystem system_;
  PolygonConditions polygonConditions_;  // ED
  SpaceNodes nodes_;
  std::vector<Vector3> targets_;
  // CV exact MC (none elsewhere): pairs found once, scales per targets, read by its compatibility.
  PinnedTrianglePairs pinnedPairs_;
  std::vector<double> pinnedPairScales_;  // CV MC: per compatibility block (pinnedPairScales)
  std::vector<Index> shapedEdges_;        // the exact problem's deviations with |e| = 1 (ED)
  bool relaxedStart_ = false;             // the next solve begins with solveRelaxed (startsRelaxed)
  bool conjugatorsStale_ = true;          // positions moved since alignConjugators last ran
  std::unique_ptr<LeastSquaresProblem> relaxed_;  // solveRelaxed's, while it runs
  std::unique_ptr<ConstrainedGaussNewton> relaxedSolver_;
  Vector relaxedX_;  // solveRelaxed's iterate, in relaxedNodes_' layout
  LeastSquaresProblem first_;
  ConstrainedGaussNewton firstSolver_;
  PreviewTracking tracking_;
  LeastSquaresProblem exactProblem_;
  std::vector<VertexPair> exactPairs_;
  std::unique_ptr<ConstrainedGaussNewton> exact_;
  Vector x_;
  Vector positions_;
  StageProgress stages_;
  std::vector<Vector3> start_;  // the caller's start shape (#V normalised, or empty: the rest)
  Index polygons_ = 0;          // constrainedPolygons: faces of four or more corners that move
  bool solved_ = false;         // the first stage has run since the cold start
  // Relaxed previews: their problem, solver and iterate once the first runs, and its targets.
  SpaceNodes relaxedNodes_;  // the relaxed problem's (ED over the extended edges, no conjugator)
  std::unique_ptr<LeastSquaresProblem> previewProblem_;
  std::unique_ptr<ConstrainedGaussNewton> previewSolver_;
  Vector previewX_;
  std::vector<Vector3> previewTargets_;
  bool previewAhead_ = false;  // the last solve was a relaxed preview: x_ is older than it
};

}  // namespace

std::unique_ptr<SolveSession> makeSpaceSession(const PolygonMesh& mesh, std::vector<Vector3> q,
                                               VertexRoles roles, const DeformOptions& options,
                                               double alphaInversion,
                                               const std::vector<Vector3>& targets,
                                               const std::vector<Vector3>& start) {
  return std::make_unique<SpaceSession>(mesh, std::move(q), std::move(roles), options,
                                        alphaInversion, targets, start);
}

}  // namespace moebius::detail
