// Drag benchmark: a persistent Deformer follows a scripted drag of one handle (60 small moves,
// one budgeted solve each, as the viewport does per redraw), then the release solve; prints the
// latency per update, the release time and the distance to a cold solve with the same targets.
//
//   build/bin/bench_drag [--shared ../shared]
//                        [--only disc,sphere,spot,cheburashka,suzanne,beast,bands,spot_quads]
//                        [--steps 60] [--iterations 1] [--seconds S] [--mode amap|mc]
//                        [--no-chord] [--warm-release] [--no-release] [--each]
//                        [--system auto|cv|ed] [--preview auto|full|relaxed] [--interval MS]
// In mode mc the release starts cold (SolveBudget::cold, as Drag Pins confirms an exact stage
// after AMAP), so it equals the cold solve bit for bit; --warm-release starts it from the
// drag's last iterate instead. AMAP and CV solves go on from the drag (after relaxed previews
// from where a cold solve starts). --no-release times the
// updates only (beast's release and cold solves take minutes); --each prints every update
// (its last iteration: step length, line search, whether it factorised afresh or reused
// earlier solves); --system
// picks the 3D system (DeformOptions::system; auto: ED on triangle meshes, CV on others);
// --preview what the updates of a polygon mesh solve (SolveBudget::preview; relaxed: ED AMAP
// without the polygons' constraints, auto: relaxed from kRelaxedPreviewPolygons polygons);
// --seconds adds a time budget per update (the add-on's: a second iteration only while the
// update is under it). preview-cold is the last update's distance to the cold solve: how far
// the preview lags (suzanne and beast are polygon meshes, whose previews are constrained; a *
// after the name marks relaxed previews).
// Before the first move, as Drag Pins does when a drag starts, one AMAP solve for the targets as
// they are (a time budget of 1 s; with chord steps where the previews are relaxed) settles the
// shape and leaves a factorisation for the first updates; warm_s is its time (setup_s the
// Deformer's construction). --interval starts the updates at most every MS milliseconds, as mouse
// moves at a redraw rate do (0: back to back).
#include <algorithm>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <map>
#include <string>
#include <thread>
#include <vector>

#include "bench_support.h"
#include "moebius/deform.h"
#include "moebius/generate.h"
#include "moebius/io.h"

namespace {

using moebius::Index;
using moebius::Vector3;

struct Scene {
  std::string name;
  moebius::Positions positions;
  moebius::PolygonList faces;
  std::vector<moebius::Pin> pins;  // the last one is dragged
  Vector3 move;
  int regionRings = -1;
};

double since(std::chrono::steady_clock::time_point start) {
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
}

// Anchors at the lowest vertices along y, the handle the highest, moved by 15% of the size.
Scene anchoredScene(const std::string& name, moebius::Positions positions,
                    moebius::PolygonList faces, Vector3 direction) {
  Scene s{name, std::move(positions), std::move(faces), {}, {}};
  std::vector<Index> order(static_cast<size_t>(s.positions.rows()));
  for (Index v = 0; v < s.positions.rows(); ++v) order[static_cast<size_t>(v)] = v;
  std::sort(order.begin(), order.end(), [&](Index a, Index b) {
    return s.positions(a, 1) != s.positions(b, 1) ? s.positions(a, 1) < s.positions(b, 1) : a < b;
  });
  for (size_t n = 0; n < 3; ++n)
    s.pins.push_back({order[n], s.positions.row(order[n]).transpose()});
  const Index handle = order.back();
  s.pins.push_back({handle, s.positions.row(handle).transpose()});
  const double size = (s.positions.colwise().maxCoeff() - s.positions.colwise().minCoeff()).norm();
  s.move = 0.15 * size * direction.normalized();
  return s;
}

// Each triangle split into three quads at its edge midpoints and centroid (spot: 17.6k quads, a
// compact polygon mesh between the bands and beast).
Scene quadSplitScene(const std::string& name, const moebius::ObjMesh& m, Vector3 direction) {
  std::vector<Vector3> points;
  for (Index v = 0; v < m.positions.rows(); ++v) points.push_back(m.positions.row(v).transpose());
  std::map<std::pair<Index, Index>, Index> midpoint;
  auto middle = [&](Index a, Index b) {
    const auto key = std::minmax(a, b);
    const auto [it, added] = midpoint.try_emplace(key, static_cast<Index>(points.size()));
    if (added) points.push_back(0.5 * (points[a] + points[b]));
    return it->second;
  };
  moebius::PolygonList faces;
  for (Index f = 0; f < m.faces.size(); ++f) {
    const Index a = m.faces.vertex(f, 0), b = m.faces.vertex(f, 1), c = m.faces.vertex(f, 2);
    const Index ab = middle(a, b), bc = middle(b, c), ca = middle(c, a);
    const Index g = static_cast<Index>(points.size());
    points.push_back((points[a] + points[b] + points[c]) / 3.0);
    faces.add({a, ab, g, ca});
    faces.add({b, bc, g, ab});
    faces.add({c, ca, g, bc});
  }
  moebius::Positions positions(static_cast<Index>(points.size()), 3);
  for (size_t v = 0; v < points.size(); ++v) positions.row(static_cast<Index>(v)) = points[v];
  return anchoredScene(name, std::move(positions), std::move(faces), direction);
}

}  // namespace

int main(int argc, char** argv) {
  std::string shared = "../shared";
  std::vector<std::string> only;
  int steps = 60, iterations = 1;
  double updateSeconds = -1.0, intervalMs = 0.0;
  bool chord = true, warmRelease = false, release = true, each = false;
  moebius::DeformMode mode = moebius::DeformMode::Amap;
  moebius::SpaceSystem spaceSystem = moebius::SpaceSystem::Auto;
  moebius::PreviewProblem previewProblem = moebius::PreviewProblem::Auto;
  for (int a = 1; a < argc; ++a) {
    const std::string arg = argv[a];
    auto value = [&]() -> std::string {
      if (a + 1 >= argc) {
        std::fprintf(stderr, "%s needs a value\n", arg.c_str());
        std::exit(2);
      }
      return argv[++a];
    };
    if (arg == "--shared") {
      shared = value();
    } else if (arg == "--only") {
      only = moebius_bench::splitList(value());
    } else if (arg == "--steps") {
      steps = std::atoi(value().c_str());
    } else if (arg == "--iterations") {
      iterations = std::atoi(value().c_str());
    } else if (arg == "--seconds") {
      updateSeconds = std::atof(value().c_str());
    } else if (arg == "--interval") {
      intervalMs = std::atof(value().c_str());
    } else if (arg == "--no-chord") {
      chord = false;
    } else if (arg == "--warm-release") {
      warmRelease = true;
    } else if (arg == "--no-release") {
      release = false;
    } else if (arg == "--system") {
      const std::string name = value();
      if (!moebius::parseSpaceSystem(name, spaceSystem)) {
        std::fprintf(stderr, "--system takes auto, cv or ed, not %s\n", name.c_str());
        return 2;
      }
    } else if (arg == "--preview") {
      const std::string name = value();
      if (!moebius::parsePreviewProblem(name, previewProblem)) {
        std::fprintf(stderr, "--preview takes auto, full or relaxed, not %s\n", name.c_str());
        return 2;
      }
    } else if (arg == "--each") {
      each = true;
    } else if (arg == "--mode") {
      const std::string m = value();
      mode = m == "mc" ? moebius::DeformMode::MetricConformal : moebius::DeformMode::Amap;
    } else {
      std::fprintf(stderr, "unknown option %s\n", arg.c_str());
      return 2;
    }
  }
  auto wanted = [&](const std::string& name) {
    return only.empty() || std::find(only.begin(), only.end(), name) != only.end();
  };
  std::vector<Scene> scenes;
  try {
    // On request only, where Full previews of a polygon mesh stop being interactive
    // (PreviewProblem::Auto's threshold): circular quad bands of 2k, 4k and 8k faces, and
    // spot's triangles split into quads.
    if (std::find(only.begin(), only.end(), "bands") != only.end()) {
      for (Index rings : {26, 51, 101}) {
        const moebius::GeneratedMesh b = moebius::circularQuadBand(rings, 80);
        scenes.push_back(anchoredScene("band_" + std::to_string((rings - 1) * 80 / 1000) + "k",
                                       b.positions, b.faces, Vector3(1.0, 0.2, 0.4)));
      }
    }
    if (std::find(only.begin(), only.end(), "spot_quads") != only.end()) {
      scenes.push_back(quadSplitScene("spot_quads", moebius::readObj(shared + "/meshes/spot.obj"),
                                      Vector3(1.0, 0.2, 0.4)));
    }
    if (wanted("disc")) {
      const moebius::GeneratedMesh d = moebius::disc(41);  // about 10k triangles
      scenes.push_back(anchoredScene("disc_10k", d.positions, d.faces, Vector3(1.0, 0.5, 0.0)));
    }
    if (wanted("sphere")) {
      const moebius::GeneratedMesh s = moebius::uvSphere(50, 100);  // 10k triangles
      scenes.push_back(anchoredScene("sphere_10k", s.positions, s.faces, Vector3(1.0, 0.3, 0.5)));
    }
    if (wanted("spot")) {
      const moebius::ObjMesh m = moebius::readObj(shared + "/meshes/spot.obj");
      scenes.push_back(anchoredScene("spot", m.positions, m.faces, Vector3(1.0, 0.2, 0.4)));
    }
    if (wanted("cheburashka")) {
      const moebius::ObjMesh m = moebius::readObj(shared + "/meshes/cheburashka.obj");
      scenes.push_back(anchoredScene("cheburashka", m.positions, m.faces, Vector3(1.0, 0.2, 0.4)));
    }
    if (wanted("suzanne")) {
      const moebius::ObjMesh m = moebius::readObj(shared + "/meshes/suzanne.obj");
      scenes.push_back(anchoredScene("suzanne", m.positions, m.faces, Vector3(1.0, 0.2, 0.4)));
    }
    if (wanted("beast")) {
      const moebius::ObjMesh m = moebius::readObj(shared + "/meshes/beast.obj");
      scenes.push_back(anchoredScene("beast", m.positions, m.faces, Vector3(1.0, 0.2, 0.4)));
    }
  } catch (const moebius::Error& error) {
    std::fprintf(stderr, "%s\n", error.what());
    return 2;
  }
  std::printf("cpu: %s\nsteps %d, %d iteration(s) per update%s, mode %s, 3D system %s\n",
              moebius_bench::cpuModel().c_str(), steps, iterations, chord ? " (chord steps)" : "",
              mode == moebius::DeformMode::Amap ? "amap" : "mc (AMAP preview, exact on release)",
              moebius_bench::systemName(spaceSystem));
  if (updateSeconds > 0.0) std::printf("time budget per update %g s\n", updateSeconds);
  if (intervalMs > 0.0) std::printf("updates start at most every %g ms\n", intervalMs);
  std::printf("%-11s %7s %9s %9s %9s %9s %9s %10s %10s %12s %12s\n", "mesh", "faces", "setup_s",
              "warm_s", "median_ms", "p90_ms", "max_ms", "release_s", "cold_s", "release-cold",
              "preview-cold");
  for (const Scene& s : scenes) {
    const moebius::PolygonMesh mesh(s.positions, s.faces);
    moebius::DeformOptions options;
    options.mode = mode;
    options.system = spaceSystem;
    auto start = std::chrono::steady_clock::now();
    moebius::Deformer deformer(mesh, s.pins, options);
    const double setup = since(start);
    std::vector<Vector3> targets;
    for (const moebius::Pin& pin : s.pins) targets.push_back(pin.target);
    moebius::SolveBudget warmBudget;
    warmBudget.exactStage = false;
    warmBudget.maxSeconds = 1.0;  // the add-on's DRAG_WARM_SECONDS
    // As Drag Pins: a relaxed drag starts with its first preview (factorising the relaxed
    // problem), others with the solution for the targets as they are.
    warmBudget.chordSteps = chord && deformer.relaxesPreviews(previewProblem);
    warmBudget.preview = previewProblem;
    start = std::chrono::steady_clock::now();
    deformer.solve(targets, warmBudget);
    const double warm = since(start);
    moebius::SolveBudget budget;
    budget.maxIterations = iterations;
    budget.exactStage = false;
    budget.chordSteps = chord;
    budget.maxSeconds = updateSeconds;
    budget.preview = previewProblem;
    std::vector<double> latencies;
    bool relaxed = false;
    const Vector3 handle = targets.back();
    moebius::SpaceSystem system = moebius::SpaceSystem::Auto;
    moebius::Positions preview;
    for (int step = 1; step <= steps; ++step) {
      targets.back() = handle + s.move * (static_cast<double>(step) / steps);
      if (intervalMs > 0.0 && step > 1) {
        std::this_thread::sleep_until(start +
                                      std::chrono::duration<double, std::milli>(intervalMs));
      }
      start = std::chrono::steady_clock::now();
      const moebius::DeformResult update = deformer.solve(targets, budget);
      system = update.system;
      relaxed = update.relaxedPreview;
      preview = update.positions;
      latencies.push_back(1e3 * since(start));
      if (each) {
        std::printf("  update %d: %.1f ms, constraint error %.2e", step, latencies.back(),
                    update.maxConstraintError);
        if (!update.history.empty()) {
          const moebius::IterationReport& last = update.history.back();
          std::printf(" (%d it, alpha %.2g, eta %.3g, step %.2e, damping %.2g, %d cg%s%s%s)",
                      update.iterations, last.alpha, last.eta, last.stepLInf, last.damping,
                      last.krylovIterations, last.corrected ? ", corrected" : "",
                      last.factorized ? ", factorised" : "",
                      last.fromEarlierSolves ? ", from earlier solves" : "");
        }
        std::printf("\n");
      }
    }
    std::vector<double> sorted = latencies;
    std::sort(sorted.begin(), sorted.end());
    std::printf("%-11s %7ld %9.3f %9.3f %9.1f %9.1f %9.1f", (s.name + (relaxed ? "*" : "")).c_str(),
                static_cast<long>(mesh.numFaces()), setup, warm, moebius_bench::median(latencies),
                sorted[sorted.size() * 9 / 10], sorted.back());
    if (!release) {
      std::printf(" %10s %10s %12s %12s\n", "-", "-", "-", "-");
      std::fflush(stdout);
      continue;
    }
    start = std::chrono::steady_clock::now();
    moebius::SolveBudget releaseBudget;
    // As Drag Pins' confirm after relaxed previews: their factorisation goes.
    releaseBudget.releaseFirstStage = relaxed;
    releaseBudget.cold = !warmRelease && mode != moebius::DeformMode::Amap &&
                         system != moebius::SpaceSystem::CornerVariables;
    const moebius::DeformResult released = deformer.solve(targets, releaseBudget);
    const double releaseSeconds = since(start);
    std::vector<moebius::Pin> pins = s.pins;
    pins.back().target = targets.back();
    start = std::chrono::steady_clock::now();
    const moebius::DeformResult cold = moebius::deform(mesh, pins, options);
    const double coldSeconds = since(start);
    const double size =
        (cold.positions.colwise().maxCoeff() - cold.positions.colwise().minCoeff()).norm();
    std::printf(" %10.3f %10.3f %12.2e %12.2e%s\n", releaseSeconds, coldSeconds,
                (released.positions - cold.positions).rowwise().norm().maxCoeff() / size,
                (preview - cold.positions).rowwise().norm().maxCoeff() / size,
                released.converged && cold.converged ? "" : "  (not converged)");
    std::fflush(stdout);
  }
  return 0;
}
