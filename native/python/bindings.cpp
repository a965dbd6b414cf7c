// pybind11 bindings of the moebius library: the native module `moebius._native`.
//
// The Python package validates arguments and converts them (float64, C order) before calling
// these functions; they still check what they rely on, so a direct call with bad input raises a
// Python exception instead of crashing. Solves and file I/O run with the GIL released.
#include <pybind11/eigen.h>
#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>
#include <pybind11/stl.h>

#include <algorithm>
#include <cstdint>
#include <exception>
#include <memory>
#include <mutex>
#include <string>
#include <utility>
#include <vector>

#include "moebius/deform.h"
#include "moebius/generate.h"
#include "moebius/interpolate.h"
#include "moebius/io.h"
#include "moebius/measures.h"
#include "moebius/mesh.h"
#include "moebius/solver.h"
#include "moebius/types.h"

namespace py = pybind11;
using namespace pybind11::literals;

namespace {

using moebius::Index;
using moebius::Pin;
using moebius::PolygonList;
using moebius::PolygonMesh;
using moebius::Positions;

/// Row-major #V by 3 doubles: a C-contiguous float64 numpy array maps without a copy.
using PositionsRef = Eigen::Ref<const Positions>;
using Texcoords = Eigen::Matrix<double, Eigen::Dynamic, 2, Eigen::RowMajor>;
using TexcoordsRef = Eigen::Ref<const Texcoords>;
/// Only safe casts (no forcecast): floats never silently become indices.
using IndexArray = py::array_t<Index, py::array::c_style>;

/// Package that holds `_errors`, taken from this module's name so a vendored copy works too.
std::string& packageName() {
  static std::string name;
  return name;
}

/// Sets the Python error to the package's class `className`, or to `fallback` when the package
/// layer is not importable (the native module used on its own).
void setError(const char* className, PyObject* fallback, const char* message) {
  PyObject* type = fallback;
  py::object cls;
  if (!packageName().empty()) {
    try {
      cls = py::module_::import((packageName() + "._errors").c_str()).attr(className);
      type = cls.ptr();
    } catch (py::error_already_set&) {
      // The import error is dropped on purpose: the library error is the one to report.
    }
  }
  PyErr_SetString(type, message);
}

void translateException(std::exception_ptr error) {
  try {
    if (error) std::rethrow_exception(error);
  } catch (const moebius::IncompatibleMeshesError& e) {
    // Before InvalidMeshError, its base: the Python class subclasses InvalidMeshError too.
    setError("IncompatibleMeshesError", PyExc_ValueError, e.what());
  } catch (const moebius::InvalidMeshError& e) {
    setError("InvalidMeshError", PyExc_ValueError, e.what());
  } catch (const moebius::InvalidPinsError& e) {
    setError("InvalidPinsError", PyExc_ValueError, e.what());
  } catch (const moebius::InvalidArgumentError& e) {
    setError("InvalidArgumentError", PyExc_ValueError, e.what());
  } catch (const moebius::ParseError& e) {
    setError("ParseError", PyExc_ValueError, e.what());
  } catch (const moebius::UnsupportedError& e) {
    setError("UnsupportedError", PyExc_NotImplementedError, e.what());
  } catch (const moebius::Error& e) {
    setError("MoebiusError", PyExc_RuntimeError, e.what());
  }
}

py::array_t<Index> toArray(const std::vector<Index>& values) {
  py::array_t<Index> out(static_cast<py::ssize_t>(values.size()));
  std::copy(values.begin(), values.end(), out.mutable_data());
  return out;
}

std::vector<Index> toVector(const IndexArray& values, const char* name) {
  if (values.ndim() != 1) {
    throw moebius::InvalidArgumentError(std::string(name) + " must be a 1-D integer array");
  }
  return std::vector<Index>(values.data(), values.data() + values.size());
}

/// Builds a PolygonList from the flat form; the library checks the offsets and indices.
PolygonList makePolygons(const IndexArray& indices, const IndexArray& offsets, const char* name) {
  PolygonList polygons;
  polygons.indices = toVector(indices, name);
  polygons.offsets = toVector(offsets, name);
  return polygons;
}

py::tuple polygonsToArrays(const PolygonList& polygons) {
  return py::make_tuple(toArray(polygons.indices), toArray(polygons.offsets));
}

/// (k,) float64 pin weights: infinity is a hard pin; an empty array makes every pin hard.
using WeightArray = py::array_t<double, py::array::c_style>;

std::vector<Pin> makePins(const IndexArray& vertices, PositionsRef targets,
                          const WeightArray& weights = WeightArray(0)) {
  const std::vector<Index> indices = toVector(vertices, "pins");
  if (static_cast<Index>(indices.size()) != targets.rows()) {
    throw moebius::InvalidArgumentError("pins and targets must have the same length (" +
                                        std::to_string(indices.size()) + " vs " +
                                        std::to_string(targets.rows()) + ")");
  }
  if (weights.ndim() != 1 ||
      (weights.size() != 0 && static_cast<std::size_t>(weights.size()) != indices.size())) {
    throw moebius::InvalidArgumentError("pin_weights must be a 1-D array with one weight a pin (" +
                                        std::to_string(indices.size()) + "), got " +
                                        std::to_string(weights.size()));
  }
  std::vector<Pin> pins(indices.size());
  for (std::size_t p = 0; p < indices.size(); ++p) {
    pins[p].vertex = indices[p];
    pins[p].target = targets.row(static_cast<Index>(p)).transpose();
    if (weights.size() != 0) pins[p].weight = weights.data()[p];
  }
  return pins;
}

/// (vertices, targets, weights) of pins; hard pins have the weight infinity.
py::tuple pinsToArrays(const std::vector<Pin>& pins) {
  py::array_t<Index> vertices(static_cast<py::ssize_t>(pins.size()));
  py::array_t<double> weights(static_cast<py::ssize_t>(pins.size()));
  Positions targets(static_cast<Index>(pins.size()), 3);
  for (std::size_t p = 0; p < pins.size(); ++p) {
    vertices.mutable_data()[p] = pins[p].vertex;
    weights.mutable_data()[p] = pins[p].weight;
    targets.row(static_cast<Index>(p)) = pins[p].target.transpose();
  }
  return py::make_tuple(vertices, py::cast(std::move(targets)), weights);
}

moebius::DeformMode parseMode(const std::string& mode) {
  if (mode == "amap") return moebius::DeformMode::Amap;
  if (mode == "mc") return moebius::DeformMode::MetricConformal;
  if (mode == "iap") return moebius::DeformMode::IntersectionAngle;
  throw moebius::InvalidArgumentError("mode must be one of 'amap', 'mc', 'iap', got '" + mode +
                                      "'");
}

moebius::Dimension parseDimension(const std::string& dimension) {
  if (dimension == "auto") return moebius::Dimension::Auto;
  if (dimension == "2d" || dimension == "2") return moebius::Dimension::Planar;
  if (dimension == "3d" || dimension == "3") return moebius::Dimension::Space;
  throw moebius::InvalidArgumentError("dim must be one of 'auto', '2d', '3d', got '" + dimension +
                                      "'");
}

moebius::SpaceSystem parseSystem(const std::string& system) {
  moebius::SpaceSystem parsed;
  if (moebius::parseSpaceSystem(system, parsed)) return parsed;
  throw moebius::InvalidArgumentError("system must be one of 'auto', 'cv', 'ed', got '" + system +
                                      "'");
}

/// "cv" or "ed" for a space solve, None for a planar one (it has no system).
py::object systemName(const moebius::DeformResult& result) {
  if (result.dimension != moebius::Dimension::Space) return py::none();
  return py::str(moebius::spaceSystemName(result.system));
}

const char* dimensionName(moebius::Dimension dimension) {
  switch (dimension) {
    case moebius::Dimension::Planar:
      return "2d";
    case moebius::Dimension::Space:
      return "3d";
    case moebius::Dimension::Auto:
      break;
  }
  return "auto";
}

py::dict reportToDict(const moebius::IterationReport& report) {
  return py::dict("iteration"_a = report.iteration, "energy"_a = report.energy,
                  "constraint_error"_a = report.constraintLInf, "alpha"_a = report.alpha,
                  "eta"_a = report.eta, "energy_linf"_a = report.energyLInf,
                  "merit"_a = report.merit, "step"_a = report.stepLInf,
                  "factorized"_a = report.factorized, "kkt"_a = report.kkt,
                  "kkt_abandoned"_a = report.kktAbandoned);
}

/// The library's progress callback for a Python `progress` (or None); it takes the GIL, so
/// the solve runs without it. Ctrl-C, a false answer or an exception from `progress` cancel
/// the solve; rethrow() re-raises that exception afterwards, with the GIL held again.
class ProgressBridge {
 public:
  explicit ProgressBridge(const py::object& progress) : progress_(progress) {}

  moebius::ProgressCallback callback() {
    return [this](const moebius::IterationReport& report) -> bool {
      py::gil_scoped_acquire gil;
      if (error_) return false;
      try {
        if (PyErr_CheckSignals() != 0) throw py::error_already_set();
        if (progress_.is_none()) return true;
        const py::object answer = progress_(reportToDict(report));
        if (answer.is_none()) return true;
        const int keepGoing = PyObject_IsTrue(answer.ptr());
        if (keepGoing < 0) throw py::error_already_set();
        return keepGoing != 0;
      } catch (...) {
        error_ = std::current_exception();
        return false;
      }
    };
  }

  void rethrow() const {
    if (error_) std::rethrow_exception(error_);
  }

 private:
  const py::object& progress_;
  std::exception_ptr error_;
};

void checkProgress(const py::object& progress) {
  if (!progress.is_none() && PyCallable_Check(progress.ptr()) == 0) {
    throw moebius::InvalidArgumentError("progress must be callable or None");
  }
}

moebius::DeformOptions deformOptions(const std::string& mode, const std::string& dimension,
                                     double alphaInversion, int maxIterations, double tolerance,
                                     const std::string& system) {
  moebius::DeformOptions options;
  options.mode = parseMode(mode);
  options.dimension = parseDimension(dimension);
  options.alphaInversion = alphaInversion;
  options.maxIterations = maxIterations;
  options.tolerance = tolerance;
  options.system = parseSystem(system);
  return options;
}

py::dict deformResultToDict(moebius::DeformResult&& result, double tolerance) {
  py::list history;
  std::string failure = moebius::failureMessage(result, tolerance);
  for (const moebius::IterationReport& report : result.history) {
    history.append(reportToDict(report));
  }
  return py::dict(
      "vertices"_a = py::cast(std::move(result.positions)), "converged"_a = result.converged,
      "cancelled"_a = result.cancelled, "dimension"_a = dimensionName(result.dimension),
      "system"_a = systemName(result), "iterations"_a = result.iterations,
      "seconds"_a = result.seconds, "energy"_a = result.energy,
      "max_constraint_error"_a = result.maxConstraintError, "max_pin_error"_a = result.maxPinError,
      "max_soft_pin_error"_a = result.maxSoftPinError,
      "rms_soft_pin_error"_a = result.rmsSoftPinError, "degenerate"_a = result.degenerate,
      "collapsed_vertices"_a =
          result.degenerate
              ? py::object(py::make_tuple(result.collapsedVertices[0], result.collapsedVertices[1]))
              : py::object(py::none()),
      "worst_edge"_a = result.worstEdge[0] >= 0
                           ? py::object(py::make_tuple(result.worstEdge[0], result.worstEdge[1]))
                           : py::object(py::none()),
      "worst_face"_a =
          result.worstFace >= 0 ? py::object(py::int_(result.worstFace)) : py::object(py::none()),
      "worst_error"_a = result.worstError, "history"_a = std::move(history),
      "failure"_a = std::move(failure));
}

py::dict deformMesh(const PolygonMesh& mesh, const IndexArray& pinVertices, PositionsRef pinTargets,
                    const std::string& mode, const std::string& dimension, double alphaInversion,
                    int maxIterations, double tolerance, const py::object& progress,
                    const std::string& system, int regionRings, const IndexArray& region,
                    const WeightArray& pinWeights, bool endAtMinimiser) {
  const std::vector<Pin> pins = makePins(pinVertices, pinTargets, pinWeights);
  moebius::DeformOptions options =
      deformOptions(mode, dimension, alphaInversion, maxIterations, tolerance, system);
  options.endAtConstrainedMinimiser = endAtMinimiser;
  if (regionRings < -1) {
    throw moebius::InvalidArgumentError(
        "region_rings must be -1 (the whole mesh) or a whole number >= 0, got " +
        std::to_string(regionRings));
  }
  options.regionRings = regionRings;
  options.regionVertices = toVector(region, "region");

  // An exception from the callback (or Ctrl-C) cancels the solve and is re-raised afterwards.
  ProgressBridge bridge(progress);
  options.progress = bridge.callback();

  moebius::DeformResult result;
  {
    py::gil_scoped_release release;
    result = moebius::deform(mesh, pins, options);
  }
  bridge.rethrow();
  return deformResultToDict(std::move(result), options.tolerance);
}

py::dict projectMesh(const PolygonMesh& mesh, PositionsRef shape, const IndexArray& pinVertices,
                     PositionsRef pinTargets, const WeightArray& pinWeights, double weight,
                     const std::string& mode, const std::string& dimension, double alphaInversion,
                     int maxIterations, double tolerance, const py::object& progress,
                     const std::string& system) {
  const std::vector<Pin> pins = makePins(pinVertices, pinTargets, pinWeights);
  moebius::DeformOptions options =
      deformOptions(mode, dimension, alphaInversion, maxIterations, tolerance, system);
  const Positions positions = shape;
  ProgressBridge bridge(progress);
  options.progress = bridge.callback();

  moebius::DeformResult result;
  {
    py::gil_scoped_release release;
    result = moebius::project(mesh, positions, pins, weight, options);
  }
  bridge.rethrow();
  return deformResultToDict(std::move(result), options.tolerance);
}

/// A Deformer with a lock: solve() runs without the GIL, and one object is not thread-safe.
/// `progress` is the running solve's callback; the Deformer's own options call it through a
/// forwarder set at construction (the library keeps the options of the constructor).
struct PyDeformer {
  std::unique_ptr<moebius::Deformer> deformer;
  double tolerance = 0.0;
  moebius::ProgressCallback progress;
  std::mutex mutex;
};

std::unique_ptr<PyDeformer> makeDeformer(const PolygonMesh& mesh, const IndexArray& pinVertices,
                                         PositionsRef pinTargets, const WeightArray& pinWeights,
                                         const std::string& mode, const std::string& dimension,
                                         double alphaInversion, int maxIterations, double tolerance,
                                         const std::string& system, int regionRings,
                                         const IndexArray& region, bool endAtMinimiser) {
  const std::vector<Pin> pins = makePins(pinVertices, pinTargets, pinWeights);
  moebius::DeformOptions options =
      deformOptions(mode, dimension, alphaInversion, maxIterations, tolerance, system);
  options.endAtConstrainedMinimiser = endAtMinimiser;
  if (regionRings < -1) {
    throw moebius::InvalidArgumentError(
        "region_rings must be -1 (the whole mesh) or a whole number >= 0, got " +
        std::to_string(regionRings));
  }
  options.regionRings = regionRings;
  options.regionVertices = toVector(region, "region");
  auto out = std::make_unique<PyDeformer>();
  out->tolerance = options.tolerance;
  PyDeformer* self = out.get();  // the holder keeps this address for the object's life
  options.progress = [self](const moebius::IterationReport& report) {
    return self->progress ? self->progress(report) : true;
  };
  py::gil_scoped_release release;
  out->deformer = std::make_unique<moebius::Deformer>(mesh, pins, options);
  return out;
}

moebius::PreviewProblem parsePreview(const std::string& preview) {
  moebius::PreviewProblem parsed;
  if (moebius::parsePreviewProblem(preview, parsed)) return parsed;
  throw moebius::InvalidArgumentError("preview must be auto, full or relaxed, got " + preview);
}

/// One budgeted solve; `useTargets` false continues with the current targets.
py::dict deformerSolve(PyDeformer& self, PositionsRef targets, bool useTargets, int maxIterations,
                       double maxSeconds, bool exactStage, bool chordSteps,
                       const py::object& progress, bool endsAllowance, bool cold, bool releaseFirst,
                       const std::string& preview) {
  checkProgress(progress);
  const moebius::PreviewProblem previewProblem = parsePreview(preview);
  std::vector<moebius::Vector3> moved;
  if (useTargets) {
    moved.reserve(static_cast<std::size_t>(targets.rows()));
    for (Index p = 0; p < targets.rows(); ++p) moved.push_back(targets.row(p).transpose());
  }
  moebius::SolveBudget budget;
  budget.maxIterations = maxIterations;
  budget.maxSeconds = maxSeconds;
  budget.exactStage = exactStage;
  budget.chordSteps = chordSteps;
  budget.endsAllowance = endsAllowance;
  budget.cold = cold;
  budget.releaseFirstStage = releaseFirst;
  budget.preview = previewProblem;
  ProgressBridge bridge(progress);
  moebius::DeformResult result;
  {
    py::gil_scoped_release release;
    // Locked without the GIL: a thread waiting here must not block the one running.
    const std::lock_guard<std::mutex> lock(self.mutex);
    struct Forward {
      PyDeformer& self;
      ~Forward() { self.progress = nullptr; }
    } forward{self};
    self.progress = bridge.callback();
    result = useTargets ? self.deformer->solve(moved, budget) : self.deformer->solve(budget);
  }
  bridge.rethrow();
  const bool exhausted = result.budgetExhausted;
  const bool relaxed = result.relaxedPreview;
  py::dict out = deformResultToDict(std::move(result), self.tolerance);
  out["budget_exhausted"] = exhausted;
  out["relaxed_preview"] = relaxed;
  return out;
}

moebius::InterpolationOptions interpolationOptions(bool metricConformal,
                                                   const std::string& dimension, int maxIterations,
                                                   double tolerance) {
  moebius::InterpolationOptions options;
  options.metricConformal = metricConformal;
  options.dimension = parseDimension(dimension);
  options.maxIterations = maxIterations;
  options.tolerance = tolerance;
  return options;
}

/// An Interpolator with a lock: at(t) runs without the GIL, and one object is not thread-safe.
struct PyInterpolator {
  std::unique_ptr<moebius::Interpolator> interpolator;
  double tolerance = 0.0;
  std::mutex mutex;
};

py::dict interpolationToDict(moebius::InterpolationResult&& result, double tolerance) {
  std::string failure = moebius::failureMessage(result, tolerance);
  return py::dict("vertices"_a = py::cast(std::move(result.positions)), "t"_a = result.t,
                  "converged"_a = result.converged, "cancelled"_a = result.cancelled,
                  "iterations"_a = result.iterations, "seconds"_a = result.seconds,
                  "energy"_a = result.energy, "max_constraint_error"_a = result.maxConstraintError,
                  "failure"_a = std::move(failure));
}

std::unique_ptr<PyInterpolator> makeInterpolator(const PolygonMesh& mesh, PositionsRef to,
                                                 bool metricConformal, const std::string& dimension,
                                                 int maxIterations, double tolerance) {
  const moebius::InterpolationOptions options =
      interpolationOptions(metricConformal, dimension, maxIterations, tolerance);
  const Positions positions = to;
  auto out = std::make_unique<PyInterpolator>();
  out->tolerance = tolerance;
  py::gil_scoped_release release;
  out->interpolator = std::make_unique<moebius::Interpolator>(mesh, positions, options);
  return out;
}

py::dict interpolatorAt(PyInterpolator& self, double t, const py::object& progress) {
  checkProgress(progress);
  ProgressBridge bridge(progress);
  const moebius::ProgressCallback callback = bridge.callback();
  moebius::InterpolationResult result;
  {
    py::gil_scoped_release release;
    // Locked without the GIL: a thread waiting here must not block the one running.
    const std::lock_guard<std::mutex> lock(self.mutex);
    result = self.interpolator->at(t, callback);
  }
  bridge.rethrow();
  return interpolationToDict(std::move(result), self.tolerance);
}

py::dict interpolateMesh(const PolygonMesh& mesh, PositionsRef to, double t, bool metricConformal,
                         const std::string& dimension, int maxIterations, double tolerance) {
  const moebius::InterpolationOptions options =
      interpolationOptions(metricConformal, dimension, maxIterations, tolerance);
  const Positions positions = to;
  moebius::InterpolationResult result;
  {
    py::gil_scoped_release release;
    result = moebius::interpolate(mesh, positions, t, options);
  }
  return interpolationToDict(std::move(result), tolerance);
}

py::dict measureMesh(const PolygonMesh& mesh, PositionsRef deformed) {
  const Positions positions = deformed;
  moebius::DeformationMeasures measures;
  {
    py::gil_scoped_release release;
    measures = moebius::measureDeformation(mesh, positions);
  }
  py::object flipped = py::none();
  if (measures.flippedFaces >= 0) flipped = py::int_(measures.flippedFaces);
  return py::dict("quasiconformal"_a = py::cast(std::move(measures.quasiconformal)),
                  "mc_error"_a = py::cast(std::move(measures.metricConformal)),
                  "iap_error"_a = py::cast(std::move(measures.intersectionAngle)),
                  "concyclicity"_a = py::cast(std::move(measures.concyclicity)),
                  "polygon_cross_ratio"_a = py::cast(std::move(measures.polygonCrossRatio)),
                  "flipped_faces"_a = flipped);
}

py::array_t<Index> vertexFans(const PolygonMesh& mesh) {
  py::array_t<Index> out(static_cast<py::ssize_t>(mesh.numVertices()));
  Index* data = out.mutable_data();
  for (Index v = 0; v < mesh.numVertices(); ++v) data[v] = mesh.vertexFans(v);
  return out;
}

py::array_t<Index> interiorEdges(const PolygonMesh& mesh) {
  const std::vector<moebius::Flap>& flaps = mesh.interiorFlaps();
  py::array_t<Index> out({static_cast<py::ssize_t>(flaps.size()), py::ssize_t{2}});
  Index* data = out.mutable_data();
  for (std::size_t e = 0; e < flaps.size(); ++e) {
    data[2 * e] = flaps[e].i;
    data[2 * e + 1] = flaps[e].k;
  }
  return out;
}

double maxPinErrorOf(PositionsRef positions, const IndexArray& pinVertices,
                     PositionsRef pinTargets) {
  return moebius::maxPinError(positions, makePins(pinVertices, pinTargets));
}

py::dict objToDict(moebius::ObjMesh&& obj) {
  py::object faceTexcoords = py::none();
  if (!obj.faceTexcoords.indices.empty()) {
    faceTexcoords = polygonsToArrays(obj.faceTexcoords);
  }
  return py::dict(
      "positions"_a = py::cast(std::move(obj.positions)), "faces"_a = polygonsToArrays(obj.faces),
      "texcoords"_a = py::cast(std::move(obj.texcoords)), "face_texcoords"_a = faceTexcoords);
}

void writeObjFile(const std::string& path, PositionsRef positions, const IndexArray& faceIndices,
                  const IndexArray& faceOffsets, TexcoordsRef texcoords,
                  const IndexArray& texcoordIndices, const IndexArray& texcoordOffsets) {
  moebius::ObjMesh obj;
  obj.positions = positions;
  obj.faces = makePolygons(faceIndices, faceOffsets, "faces");
  obj.texcoords = texcoords;
  obj.faceTexcoords = makePolygons(texcoordIndices, texcoordOffsets, "face_texcoords");
  py::gil_scoped_release release;
  moebius::writeObj(path, obj, obj.positions);
}

py::tuple generatedToTuple(moebius::GeneratedMesh&& mesh) {
  return py::make_tuple(py::cast(std::move(mesh.positions)), toArray(mesh.faces.indices),
                        toArray(mesh.faces.offsets));
}

void checkPositive(Index value, const char* name) {
  if (value < 1) {
    throw moebius::InvalidArgumentError(std::string(name) + " must be a positive integer, got " +
                                        std::to_string(value));
  }
}

}  // namespace

PYBIND11_MODULE(_native, m) {
  m.doc() = "Native core of the moebius package (use the functions of `moebius` instead).";
  {
    const std::string name = py::str(m.attr("__name__"));
    const std::size_t dot = name.rfind('.');
    packageName() = dot == std::string::npos ? std::string() : name.substr(0, dot);
  }
  py::register_exception_translator(&translateException);

  py::class_<PolygonMesh>(m, "Mesh",
                          "Validated polygon mesh with half-edge topology (moebius::PolygonMesh).")
      .def(py::init(
               [](PositionsRef positions, const IndexArray& indices, const IndexArray& offsets) {
                 const Positions copy = positions;
                 const PolygonList faces = makePolygons(indices, offsets, "faces");
                 py::gil_scoped_release release;
                 return std::make_unique<PolygonMesh>(copy, faces);
               }),
           "positions"_a, "face_indices"_a, "face_offsets"_a,
           "Builds the mesh from (n, 3) float64 positions and faces in flat form (indices, and "
           "offsets rising from 0); raises InvalidMeshError naming the bad face, edge or vertex.")
      .def_property_readonly("num_vertices", &PolygonMesh::numVertices)
      .def_property_readonly("num_faces", &PolygonMesh::numFaces)
      .def_property_readonly("num_edges", &PolygonMesh::numEdges)
      .def_property_readonly("num_halfedges", &PolygonMesh::numHalfedges)
      .def_property_readonly("num_components", &PolygonMesh::numComponents)
      .def_property_readonly("max_face_degree", &PolygonMesh::maxFaceDegree)
      .def_property_readonly("is_triangle_mesh", &PolygonMesh::isTriangleMesh)
      .def_property_readonly("bounding_box_diagonal", &PolygonMesh::boundingBoxDiagonal)
      .def_property_readonly(
          "positions", [](const PolygonMesh& mesh) { return Positions(mesh.positions()); },
          "(n, 3) float64 copy of the rest positions.")
      .def_property_readonly(
          "faces", [](const PolygonMesh& mesh) { return polygonsToArrays(mesh.faces()); },
          "(indices, offsets) int64 arrays of the faces.")
      .def_property_readonly("interior_edges", &interiorEdges,
                             "(#I, 2) int64 array of the (i, k) vertex pairs of interior edges, in "
                             "measure order.")
      .def_property_readonly("vertex_fans", &vertexFans,
                             "(n,) int64 number of face fans around each vertex: 1 for a manifold "
                             "vertex, more for a pinched one, 0 for an unreferenced one.")
      .def("is_planar", &moebius::isPlanar, "True when every referenced vertex lies in one plane.")
      .def("__repr__", [](const PolygonMesh& mesh) {
        return "<moebius._native.Mesh with " + std::to_string(mesh.numVertices()) +
               " vertices and " + std::to_string(mesh.numFaces()) + " faces>";
      });

  m.def("deform", &deformMesh, "mesh"_a, "pin_vertices"_a, "pin_targets"_a, "mode"_a = "amap",
        "dimension"_a = "auto", "alpha_inv"_a = -1.0, "max_iters"_a = 200, "tolerance"_a = 1e-10,
        "progress"_a = py::none(), "system"_a = "auto", "region_rings"_a = -1,
        "region"_a = IndexArray(0), "pin_weights"_a = WeightArray(0), "end_at_minimiser"_a = true,
        "Deforms `mesh` with (k,) int64 pins and (k, 3) float64 targets; returns a dict of the "
        "result. `system` is 'auto', 'cv' or 'ed' (space solves); `region_rings` >= 0 and the "
        "(r,) int64 `region` restrict which vertices move (-1 and empty: no restriction); "
        "(k,) float64 `pin_weights` make pins soft (infinity: hard; empty: all hard); "
        "`end_at_minimiser` ends the exact stage (and CV AMAP where the moving faces are "
        "triangles) at the constrained minimiser (false: where its path freezes the energy). The "
        "GIL is released during the solve; `progress(report)` is called with it held and "
        "cancels when it returns a false value other than None or raises.");
  m.def("project", &projectMesh, "mesh"_a, "shape"_a, "pin_vertices"_a, "pin_targets"_a,
        "pin_weights"_a = WeightArray(0), "weight"_a = 1.0, "mode"_a = "amap",
        "dimension"_a = "auto", "alpha_inv"_a = -1.0, "max_iters"_a = 200, "tolerance"_a = 1e-10,
        "progress"_a = py::none(), "system"_a = "auto",
        "Projects the (n, 3) float64 `shape` onto the piecewise-Möbius deformations of `mesh`: "
        "every vertex is a soft pin of `weight` towards `shape` except the given pins (hard or "
        "soft by `pin_weights`); returns a dict as deform does. The GIL is released during the "
        "solve; `progress` as for deform.");
  py::class_<PyInterpolator>(m, "Interpolator",
                             "Interpolation between two poses of one mesh (moebius::Interpolator); "
                             "the extraction happens once, in the constructor.")
      .def(py::init(&makeInterpolator), "mesh"_a, "to_positions"_a, "mc"_a = false,
           "dimension"_a = "auto", "max_iters"_a = 200, "tolerance"_a = 1e-10,
           // The mesh stays alive as long as the interpolator.
           py::keep_alive<1, 2>(),
           "Extracts the Möbius errors taking `mesh` (M0) to the (n, 3) float64 positions M1 "
           "with the GIL released; raises IncompatibleMeshesError naming the face, edge or "
           "vertex when the poses are not related by a piecewise Möbius map.")
      .def("at", &interpolatorAt, "t"_a, "progress"_a = py::none(),
           "The pose at t (t < 0 and t > 1 extrapolate) as a dict; the GIL is released during "
           "the solve and `progress(report)` is called as for deform.")
      .def_property_readonly(
          "dimension",
          [](const PyInterpolator& self) { return dimensionName(self.interpolator->dimension()); },
          "'2d' or '3d'.")
      .def_property_readonly(
          "error_modulus",
          [](const PyInterpolator& self) { return self.interpolator->errorModulus(); },
          "(#I,) |Gamma| of the Möbius error of each interior edge (mesh.interior_edges order).")
      .def_property_readonly(
          "error_angle", [](const PyInterpolator& self) { return self.interpolator->errorAngle(); },
          "(#I,) arg(Gamma) in [0, pi] of the Möbius error of each interior edge.")
      .def_property_readonly(
          "extraction_seconds",
          [](const PyInterpolator& self) { return self.interpolator->extractionSeconds(); })
      .def_property_readonly("extraction_iterations", [](const PyInterpolator& self) {
        return self.interpolator->extractionIterations();
      });
  py::class_<PyDeformer>(m, "Deformer",
                         "A deformation kept between solves (moebius::Deformer): topology, "
                         "assembled systems, factorisation and the last iterate.")
      .def(py::init(&makeDeformer), "mesh"_a, "pin_vertices"_a, "pin_targets"_a,
           "pin_weights"_a = WeightArray(0), "mode"_a = "amap", "dimension"_a = "auto",
           "alpha_inv"_a = -1.0, "max_iters"_a = 200, "tolerance"_a = 1e-10, "system"_a = "auto",
           "region_rings"_a = -1, "region"_a = IndexArray(0), "end_at_minimiser"_a = true,
           // The mesh stays alive as long as the deformer.
           py::keep_alive<1, 2>(),
           "Sets up the deformation of `mesh` with (k,) int64 pins, their (k, 3) float64 first "
           "targets and (k,) float64 weights (empty: all hard), with the GIL released; raises "
           "as deform does.")
      .def("solve", &deformerSolve, "targets"_a, "use_targets"_a, "max_iters"_a = -1,
           "max_seconds"_a = -1.0, "exact"_a = true, "chord"_a = false, "progress"_a = py::none(),
           "ends_allowance"_a = false, "cold"_a = false, "release_first"_a = false,
           "preview"_a = "auto",
           "Solves with new (k, 3) float64 targets, one per pin given to the constructor "
           "(use_targets false: the current ones), within the budget (max_iters <= 0: the "
           "constructor's limit; max_seconds <= 0: no time limit; it stops after the iteration "
           "that passes max_seconds or before one that would, at the last one's duration); "
           "`exact` false previews an exact mode with AMAP, `chord` reuses the last "
           "factorisation (rounded to single precision for 3D triangle meshes; conjugate "
           "gradients on the current matrix, preconditioned by it, rounded, where its own step "
           "fails), "
           "`ends_allowance` makes "
           "running out of max_iters a final answer that names the worst element, `cold` starts "
           "from where deform() starts (the same result bit for bit), `release_first` frees "
           "the AMAP stage's factorisation before the exact stage, `preview` (auto, full or "
           "relaxed) says what chord-step solves of a 3D polygon mesh solve. Returns a dict as "
           "deform does plus budget_exhausted and relaxed_preview. The GIL is released, calls on "
           "one object run one at a time.")
      .def(
          "relaxes_previews",
          [](PyDeformer& self, const std::string& preview) {
            const moebius::PreviewProblem problem = parsePreview(preview);
            py::gil_scoped_release release;
            const std::lock_guard<std::mutex> lock(self.mutex);
            return self.deformer->relaxesPreviews(problem);
          },
          "preview"_a,
          "Whether chord-step solves with `preview` (auto, full or relaxed) solve the relaxed "
          "problem.")
      .def_property_readonly(
          "pins",
          [](PyDeformer& self) {
            std::vector<Pin> pins;
            {
              py::gil_scoped_release release;
              const std::lock_guard<std::mutex> lock(self.mutex);
              pins = self.deformer->pins();
            }
            return pinsToArrays(pins);
          },
          "(vertices, targets, weights) of the validated pins (duplicates merged) with their "
          "current targets.");
  m.def("interpolate", &interpolateMesh, "mesh"_a, "to_positions"_a, "t"_a, "mc"_a = false,
        "dimension"_a = "auto", "max_iters"_a = 200, "tolerance"_a = 1e-10,
        "One pose at t between `mesh` and the (n, 3) float64 positions M1, as a dict; the GIL is "
        "released during extraction and solve.");
  m.def(
      "validate_pins",
      [](const PolygonMesh& mesh, const IndexArray& vertices, PositionsRef targets,
         const WeightArray& weights) {
        return pinsToArrays(moebius::validatePins(mesh, makePins(vertices, targets, weights)));
      },
      "mesh"_a, "pin_vertices"_a, "pin_targets"_a, "pin_weights"_a = WeightArray(0),
      "Checks pins against `mesh` (raises InvalidPinsError); returns the merged (vertices, "
      "targets, weights).");
  m.def("measure", &measureMesh, "mesh"_a, "deformed"_a,
        "Measures of (n, 3) deformed positions against the rest shape of `mesh`, as a dict of "
        "arrays.");
  m.def("max_pin_error", &maxPinErrorOf, "positions"_a, "pin_vertices"_a, "pin_targets"_a,
        "Largest distance between a pinned vertex of (n, 3) positions and its target.");
  m.def("face_concyclicity", &moebius::faceConcyclicity, "mesh"_a, "positions"_a,
        "(#F,) concyclicity of the faces of `mesh` at (n, 3) positions.");

  m.def(
      "read_obj",
      [](const std::string& path) {
        moebius::ObjMesh obj;
        {
          py::gil_scoped_release release;
          obj = moebius::readObj(path);
        }
        return objToDict(std::move(obj));
      },
      "path"_a, "Reads an OBJ file; raises ParseError \"FILE:LINE: what is wrong\".");
  m.def(
      "parse_obj",
      [](const std::string& text, const std::string& name) {
        return objToDict(moebius::parseObj(text, name));
      },
      "text"_a, "name"_a = "<string>", "Parses OBJ text; raises ParseError.");
  m.def("write_obj", &writeObjFile, "path"_a, "positions"_a, "face_indices"_a, "face_offsets"_a,
        "texcoords"_a, "texcoord_indices"_a, "texcoord_offsets"_a,
        "Writes an OBJ file atomically (empty texcoord indices: no texture coordinates).");
  m.def(
      "read_pins",
      [](const std::string& path) {
        std::vector<Pin> pins;
        {
          py::gil_scoped_release release;
          pins = moebius::readPins(path);
        }
        return pinsToArrays(pins);
      },
      "path"_a,
      "Reads a pin file; returns ((k,) int64 vertices, (k, 3) float64 targets, (k,) float64 "
      "weights, infinity for a hard pin).");
  m.def(
      "parse_pins",
      [](const std::string& text, const std::string& name) {
        return pinsToArrays(moebius::parsePins(text, name));
      },
      "text"_a, "name"_a = "<string>", "Parses pin-file text; raises ParseError.");

  m.def(
      "triangle_grid",
      [](Index nx, Index ny, double width, double height) {
        checkPositive(nx, "nx");
        checkPositive(ny, "ny");
        return generatedToTuple(moebius::triangleGrid(nx, ny, width, height));
      },
      "nx"_a, "ny"_a, "width"_a = 1.0, "height"_a = 1.0);
  m.def(
      "quad_grid",
      [](Index nx, Index ny, double width, double height) {
        checkPositive(nx, "nx");
        checkPositive(ny, "ny");
        return generatedToTuple(moebius::quadGrid(nx, ny, width, height));
      },
      "nx"_a, "ny"_a, "width"_a = 1.0, "height"_a = 1.0);
  m.def(
      "disc",
      [](Index rings) {
        checkPositive(rings, "rings");
        return generatedToTuple(moebius::disc(rings));
      },
      "rings"_a);
  m.def(
      "random_delaunay",
      [](Index count, std::uint64_t seed) {
        checkPositive(count, "count");
        return generatedToTuple(moebius::randomDelaunay(count, seed));
      },
      "count"_a, "seed"_a = 0);
  m.def(
      "uv_sphere",
      [](Index stacks, Index slices) {
        checkPositive(stacks, "stacks");
        checkPositive(slices, "slices");
        return generatedToTuple(moebius::uvSphere(stacks, slices));
      },
      "stacks"_a, "slices"_a);
  m.def(
      "circular_quad_band",
      [](Index rings, Index segments) {
        checkPositive(rings, "rings");
        checkPositive(segments, "segments");
        return generatedToTuple(moebius::circularQuadBand(rings, segments));
      },
      "rings"_a, "segments"_a);
}
