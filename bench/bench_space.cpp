// Space (3D) deformation benchmark (issue 3): AMAP and exact MC with the CV and ED systems on
// spot_pull, cow_twist, cheburashka, beast_pull and generated UV spheres, timed per case with the
// peak memory of that case alone.
//
// Every (case, repetition) runs in a forked child that loads or generates its own mesh, so the
// parent stays small and each peak RSS (ru_maxrss of the child) belongs to one case. A case has a
// wall-clock limit: the progress callback cancels the solve once it is exceeded (so the table can
// still say how many iterations were done), and alarm() in the child plus SIGKILL from the parent
// end a case that does not reach a callback in time. The whole run has a budget too: a case that
// cannot start with enough of it left is skipped, and a case's limit never exceeds what is left.
#include <sys/resource.h>
#include <sys/select.h>
#include <sys/types.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <csignal>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <ctime>
#include <exception>
#include <fstream>
#include <limits>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

#include "bench_support.h"
#include "moebius/deform.h"
#include "moebius/generate.h"
#include "moebius/io.h"
#include "moebius/measures.h"
#include "moebius/mesh.h"
#include "moebius/types.h"
#include "space_cases.h"

namespace {

using moebius_bench::cheburashkaPins;
using moebius_bench::cpuModel;
using moebius_bench::fixed;
using moebius_bench::median;
using moebius_bench::procStatusKiB;
using moebius_bench::splitList;
using moebius_bench::writeAll;

using moebius::DeformMode;
using moebius::Index;
using moebius::SpaceSystem;
using moebius_bench::systemName;
using Clock = std::chrono::steady_clock;

constexpr double kPi = 3.14159265358979323846;

// ---------------------------------------------------------------------------------------------
// Inputs

struct CaseInput {
  moebius::Positions positions;
  moebius::PolygonList faces;
  std::vector<moebius::Pin> pins;
};

enum class Source { File, Cheburashka, Sphere, QuadBand };

struct MeshSpec {
  std::string name;
  Source source = Source::File;
  std::string obj, pins;         // Source::File: file names under shared/meshes and shared/cases
  Index stacks = 0, slices = 0;  // Source::Sphere; rings and segments for Source::QuadBand
};

// The vertex nearest to p among those not chosen yet.
Index nearestVertex(const moebius::Positions& positions, const Eigen::Vector3d& p,
                    const std::vector<Index>& chosen) {
  Index best = -1;
  double bestDistance = std::numeric_limits<double>::infinity();
  for (Index v = 0; v < positions.rows(); ++v) {
    if (std::find(chosen.begin(), chosen.end(), v) != chosen.end()) continue;
    const double d = (positions.row(v).transpose() - p).norm();
    if (d < bestDistance) {
      bestDistance = d;
      best = v;
    }
  }
  return best;
}

// Unit UV sphere. Anchors: the 4 vertices nearest to polar angle 150 degrees at azimuths 0, 90,
// 180, 270 (a ring around the south pole region), kept. Handle: the 4 nearest to polar angle 30
// degrees at the same azimuths, moved by 0.35 (10% of the bounding-box diagonal, 2 sqrt 3) in
// +x. The pins sit at fixed angles, so the deformation is the same at every resolution.
std::vector<moebius::Pin> spherePins(const moebius::Positions& positions) {
  std::vector<Index> chosen;
  std::vector<moebius::Pin> pins;
  for (int group = 0; group < 2; ++group) {
    const double polar = (group == 0 ? 150.0 : 30.0) * kPi / 180.0;
    for (int a = 0; a < 4; ++a) {
      const double azimuth = 0.5 * kPi * a;
      const Eigen::Vector3d p(std::sin(polar) * std::cos(azimuth),
                              std::sin(polar) * std::sin(azimuth), std::cos(polar));
      const Index v = nearestVertex(positions, p, chosen);
      chosen.push_back(v);
      Eigen::Vector3d target = positions.row(v).transpose();
      if (group == 1) target.x() += 0.35;
      pins.push_back({v, target});
    }
  }
  return pins;
}

// Circular quad band: the vertices nearest the two low corners of the bounding box stay, the two
// nearest the high ones move sideways by 15% of the diagonal (the pull of the native tests).
std::vector<moebius::Pin> quadBandPins(const moebius::Positions& p) {
  const Eigen::Vector3d lower = p.colwise().minCoeff(), upper = p.colwise().maxCoeff();
  std::vector<Index> chosen;
  std::vector<moebius::Pin> pins;
  for (const Eigen::Vector3d& at : {lower, Eigen::Vector3d(upper.x(), lower.y(), lower.z())}) {
    const Index v = nearestVertex(p, at, chosen);
    chosen.push_back(v);
    pins.push_back({v, p.row(v).transpose()});
  }
  const Eigen::Vector3d move = 0.15 * (upper - lower).norm() * Eigen::Vector3d(0.6, 0.8, 0.0);
  for (const Eigen::Vector3d& at : {upper, Eigen::Vector3d(lower.x(), upper.y(), upper.z())}) {
    const Index v = nearestVertex(p, at, chosen);
    chosen.push_back(v);
    pins.push_back({v, p.row(v).transpose() + move});
  }
  return pins;
}

CaseInput loadCase(const MeshSpec& spec, const std::string& shared) {
  CaseInput input;
  if (spec.source == Source::Sphere || spec.source == Source::QuadBand) {
    const bool sphere = spec.source == Source::Sphere;
    moebius::GeneratedMesh mesh = sphere ? moebius::uvSphere(spec.stacks, spec.slices)
                                         : moebius::circularQuadBand(spec.stacks, spec.slices);
    input.positions = std::move(mesh.positions);
    input.faces = std::move(mesh.faces);
    input.pins = sphere ? spherePins(input.positions) : quadBandPins(input.positions);
    return input;
  }
  moebius::ObjMesh obj = moebius::readObj(shared + "/meshes/" + spec.obj);
  input.positions = std::move(obj.positions);
  input.faces = std::move(obj.faces);
  input.pins = spec.source == Source::Cheburashka
                   ? cheburashkaPins(input.positions)
                   : moebius::readPins(shared + "/cases/" + spec.pins);
  return input;
}

// ---------------------------------------------------------------------------------------------
// Cases

struct Case {
  MeshSpec mesh;
  SpaceSystem system = SpaceSystem::EdgeDeviation;
  DeformMode mode = DeformMode::Amap;
  int regionRings = -1;
  int timeoutSeconds = 300;
  int repeat = 3;  // upper bound; runs slower than --repeat-below are not repeated
};

const char* modeName(DeformMode mode) {
  switch (mode) {
    case DeformMode::Amap:
      return "AMAP";
    case DeformMode::MetricConformal:
      return "MC";
    case DeformMode::IntersectionAngle:
      return "IAP";
  }
  return "?";
}

std::string caseLabel(const Case& c) {
  std::string label = c.mesh.name + ":" + systemName(c.system) + ":" + modeName(c.mode);
  if (c.regionRings >= 0) label += ":r" + std::to_string(c.regionRings);
  return label;
}

MeshSpec fileMesh(const std::string& name, const std::string& obj, const std::string& pins) {
  MeshSpec spec;
  spec.name = name;
  spec.obj = obj;
  spec.pins = pins;
  return spec;
}

// uvSphere(stacks, slices) has 2 slices (stacks - 1) triangles; slices = 2 (stacks - 1) keeps the
// cells near square at the equator, so F = 4 (stacks - 1)^2.
MeshSpec sphereMesh(Index approxFaces) {
  const Index n = std::max<Index>(2, std::llround(std::sqrt(approxFaces / 4.0)));
  MeshSpec spec;
  spec.source = Source::Sphere;
  spec.stacks = n + 1;
  spec.slices = 2 * n;
  // The name keeps the nominal size; the table shows the exact face count.
  spec.name = "sphere_" + (approxFaces >= 1000 ? std::to_string(approxFaces / 1000) + "k"
                                               : std::to_string(approxFaces));
  return spec;
}

// circularQuadBand(rings, segments): rings x segments vertices, (rings - 1) x segments circular
// quads; the name gives the vertex count.
MeshSpec quadBandMesh(Index rings, Index segments) {
  MeshSpec spec;
  spec.source = Source::QuadBand;
  spec.stacks = rings;
  spec.slices = segments;
  spec.name = "quad_band_" + std::to_string(rings * segments);
  return spec;
}

// The default case list, in priority order (the run budget cuts from the end).
std::vector<Case> defaultCases(int timeoutSeconds, int beastTimeoutSeconds) {
  std::vector<Case> cases;
  auto add = [&](const MeshSpec& mesh, SpaceSystem system, DeformMode mode, int rings = -1,
                 int timeout = -1, int repeat = 3) {
    Case c;
    c.mesh = mesh;
    c.system = system;
    c.mode = mode;
    c.regionRings = rings;
    c.timeoutSeconds = timeout > 0 ? timeout : timeoutSeconds;
    c.repeat = repeat;
    cases.push_back(c);
  };
  auto all4 = [&](const MeshSpec& mesh) {
    add(mesh, SpaceSystem::EdgeDeviation, DeformMode::Amap);
    add(mesh, SpaceSystem::EdgeDeviation, DeformMode::MetricConformal);
    add(mesh, SpaceSystem::CornerVariables, DeformMode::Amap);
    add(mesh, SpaceSystem::CornerVariables, DeformMode::MetricConformal);
  };
  all4(fileMesh("spot_pull", "spot.obj", "spot_pull.csv"));
  all4(fileMesh("cow_twist", "cow.obj", "cow_twist.csv"));
  MeshSpec cheburashka;
  cheburashka.name = "cheburashka";
  cheburashka.source = Source::Cheburashka;
  cheburashka.obj = "cheburashka.obj";
  all4(cheburashka);
  // beast is a quad-dominant mesh (with pentagons and hexagons). The full CV solve runs once.
  const MeshSpec beast = fileMesh("beast_pull", "beast.obj", "beast_pull.csv");
  add(beast, SpaceSystem::CornerVariables, DeformMode::Amap, 30);
  add(beast, SpaceSystem::CornerVariables, DeformMode::Amap, -1, beastTimeoutSeconds, 1);
  add(beast, SpaceSystem::EdgeDeviation, DeformMode::Amap, 30);
  add(beast, SpaceSystem::EdgeDeviation, DeformMode::Amap, -1, -1, 1);
  all4(quadBandMesh(20, 80));
  all4(sphereMesh(1000));
  all4(sphereMesh(10000));
  const MeshSpec s50 = sphereMesh(50000), s100 = sphereMesh(100000), s200 = sphereMesh(200000);
  add(s50, SpaceSystem::EdgeDeviation, DeformMode::Amap);
  add(s100, SpaceSystem::EdgeDeviation, DeformMode::Amap);
  add(s200, SpaceSystem::EdgeDeviation, DeformMode::Amap);
  add(s50, SpaceSystem::EdgeDeviation, DeformMode::MetricConformal);
  add(s100, SpaceSystem::EdgeDeviation, DeformMode::MetricConformal);
  add(s50, SpaceSystem::CornerVariables, DeformMode::Amap);
  add(s100, SpaceSystem::CornerVariables, DeformMode::Amap);
  add(beast, SpaceSystem::CornerVariables, DeformMode::MetricConformal, 30);
  add(beast, SpaceSystem::EdgeDeviation, DeformMode::MetricConformal, 30, -1, 1);
  add(s50, SpaceSystem::CornerVariables, DeformMode::MetricConformal);
  add(s200, SpaceSystem::EdgeDeviation, DeformMode::MetricConformal);
  add(s200, SpaceSystem::CornerVariables, DeformMode::Amap);
  add(beast, SpaceSystem::CornerVariables, DeformMode::MetricConformal, -1, beastTimeoutSeconds, 1);
  return cases;
}

// ---------------------------------------------------------------------------------------------
// Options

struct Options {
  int repeat = 3;
  double repeatBelowSeconds = 30.0;  // a case whose first run is slower runs once
  std::string shared = "../shared";
  int maxIterations = 200;
  int timeoutSeconds = 300;
  int beastTimeoutSeconds = 900;
  double budgetMinutes = 60.0;
  double memoryLimitGiB = 12.0;   // RLIMIT_AS of each child (0: none), to spare the shared machine
  std::vector<std::string> only;  // substrings of case labels (whole labels with --exact)
  bool exact = false;
  bool list = false;
  bool pathEnd = false;  // DeformOptions::endAtConstrainedMinimiser = false
};

[[noreturn]] void usageError(const std::string& message) {
  std::fprintf(stderr,
               "bench_space: %s\n"
               "usage: bench_space [--shared DIR] [--repeat N] [--repeat-below SECONDS]\n"
               "       [--timeout SECONDS] [--beast-timeout SECONDS] [--budget-minutes M]\n"
               "       [--max-iters N] [--memory-limit-gib G (0: none)]\n"
               "       [--only LABEL,LABEL (substrings of case labels)] [--exact (whole labels)]\n"
               "       [--path-end (exact stages end on their path)] [--list]\n"
               "labels look like spot_pull:ED:MC, beast_pull:CV:AMAP:r30, sphere_50k:CV:AMAP\n",
               message.c_str());
  std::exit(2);
}

Options parseOptions(int argc, char** argv) {
  Options options;
  for (int a = 1; a < argc; ++a) {
    const std::string arg = argv[a];
    auto value = [&]() -> std::string {
      if (a + 1 >= argc) usageError(arg + " needs a value");
      return argv[++a];
    };
    try {
      if (arg == "--repeat") {
        options.repeat = std::stoi(value());
      } else if (arg == "--repeat-below") {
        options.repeatBelowSeconds = std::stod(value());
      } else if (arg == "--shared") {
        options.shared = value();
      } else if (arg == "--max-iters") {
        options.maxIterations = std::stoi(value());
      } else if (arg == "--timeout") {
        options.timeoutSeconds = std::stoi(value());
      } else if (arg == "--beast-timeout") {
        options.beastTimeoutSeconds = std::stoi(value());
      } else if (arg == "--budget-minutes") {
        options.budgetMinutes = std::stod(value());
      } else if (arg == "--memory-limit-gib") {
        options.memoryLimitGiB = std::stod(value());
      } else if (arg == "--only") {
        options.only = splitList(value());
      } else if (arg == "--exact") {
        options.exact = true;
      } else if (arg == "--path-end") {
        options.pathEnd = true;
      } else if (arg == "--list") {
        options.list = true;
      } else {
        usageError("unknown argument " + arg);
      }
    } catch (const std::logic_error&) {
      usageError("bad value for " + arg);
    }
  }
  if (options.repeat < 1) usageError("--repeat must be at least 1");
  if (options.timeoutSeconds < 1 || options.beastTimeoutSeconds < 1) {
    usageError("timeouts must be at least 1 s");
  }
  return options;
}

// ---------------------------------------------------------------------------------------------
// One measurement in a forked child

// What a child reports through its pipe; plain data so it can be written in one go.
struct CaseResult {
  bool ok = false;
  bool cancelled = false;  // stopped by the wall-clock limit
  char error[240] = {};
  Index vertices = 0, faces = 0, freeVertices = 0;
  double loadSeconds = 0.0;        // read the OBJ and pins, or generate the mesh and pins
  double meshSeconds = 0.0;        // PolygonMesh construction (topology and validation)
  double deformSeconds = 0.0;      // DeformResult::seconds
  double firstIterSeconds = 0.0;   // deform() start to the end of iteration 1 (setup + 1 iteration)
  double medianIterSeconds = 0.0;  // median time between later iteration callbacks
  int iterations = 0;
  bool converged = false;
  int systemUsed = 0;
  double maxMetricConformal = 0.0;
  double maxPolygonCrossRatio = 0.0;  // 0 on triangle meshes
  double maxConstraint = 0.0;
  double maxPinError = 0.0;
  long rssBeforeDeformKiB = 0;
};

struct Measurement {
  CaseResult result;
  long peakKiB = 0;
  double wallSeconds = 0.0;
  std::string failure;  // empty when the child reported a finished solve
};

CaseResult runCase(const Case& c, const Options& options, int limitSeconds) {
  CaseResult result;
  const auto loadStart = Clock::now();
  const CaseInput input = loadCase(c.mesh, options.shared);
  const auto meshStart = Clock::now();
  const moebius::PolygonMesh mesh(input.positions, input.faces);
  const auto meshEnd = Clock::now();
  result.loadSeconds = std::chrono::duration<double>(meshStart - loadStart).count();
  result.meshSeconds = std::chrono::duration<double>(meshEnd - meshStart).count();
  result.vertices = mesh.numVertices();
  result.faces = mesh.numFaces();

  moebius::DeformOptions deformOptions;
  deformOptions.mode = c.mode;
  deformOptions.dimension = moebius::Dimension::Space;
  deformOptions.system = c.system;
  deformOptions.regionRings = c.regionRings;
  deformOptions.maxIterations = options.maxIterations;
  deformOptions.endAtConstrainedMinimiser = !options.pathEnd;
  std::vector<double> stamps;  // seconds since deform() started, one per iteration callback
  Clock::time_point deformStart;
  deformOptions.progress = [&](const moebius::IterationReport&) {
    stamps.push_back(std::chrono::duration<double>(Clock::now() - deformStart).count());
    return stamps.back() < limitSeconds;
  };
  result.rssBeforeDeformKiB = procStatusKiB("VmRSS");
  deformStart = Clock::now();
  const moebius::DeformResult deformed = moebius::deform(mesh, input.pins, deformOptions);
  result.deformSeconds = deformed.seconds;
  result.iterations = deformed.iterations;
  result.converged = deformed.converged;
  result.cancelled = deformed.cancelled;
  result.systemUsed = static_cast<int>(deformed.system);
  result.maxPinError = deformed.maxPinError;
  result.maxConstraint = deformed.maxConstraintError;
  if (!stamps.empty()) result.firstIterSeconds = stamps.front();
  std::vector<double> gaps;
  for (size_t k = 1; k < stamps.size(); ++k) gaps.push_back(stamps[k] - stamps[k - 1]);
  result.medianIterSeconds = median(gaps);

  // Vertices that moved at all (region solves leave the rest exactly at rest).
  for (Index v = 0; v < mesh.numVertices(); ++v) {
    if ((deformed.positions.row(v) - input.positions.row(v)).squaredNorm() > 0.0) {
      ++result.freeVertices;
    }
  }
  const moebius::DeformationMeasures measures =
      moebius::measureDeformation(mesh, deformed.positions);
  result.maxMetricConformal =
      measures.metricConformal.size() ? measures.metricConformal.maxCoeff() : 0.0;
  result.maxPolygonCrossRatio =
      measures.polygonCrossRatio.size() ? measures.polygonCrossRatio.maxCoeff() : 0.0;
  result.ok = true;
  return result;
}

Measurement measureInChild(const Case& c, const Options& options, int limitSeconds) {
  Measurement measurement;
  int fds[2];
  if (pipe(fds) != 0) {
    measurement.failure = "pipe failed";
    return measurement;
  }
  std::fflush(nullptr);
  const auto start = Clock::now();
  const pid_t pid = fork();
  if (pid < 0) {
    measurement.failure = "fork failed";
    return measurement;
  }
  if (pid == 0) {
    close(fds[0]);
    // CHOLMOD prints its warnings (e.g. "matrix not positive definite", after which the solver
    // damps and retries) to stdout; keep them out of the table.
    dup2(STDERR_FILENO, STDOUT_FILENO);
    if (options.memoryLimitGiB > 0.0) {
      const rlim_t bytes = static_cast<rlim_t>(options.memoryLimitGiB * 1024.0 * 1024.0 * 1024.0);
      struct rlimit limit {
        bytes, bytes
      };
      setrlimit(RLIMIT_AS, &limit);
    }
    // The soft limit is the progress callback; SIGALRM (default action: terminate) is the hard
    // one, for a setup or an iteration that overruns it by a lot.
    alarm(static_cast<unsigned>(limitSeconds + 30 + limitSeconds / 4));
    CaseResult result;
    try {
      result = runCase(c, options, limitSeconds);
    } catch (const std::exception& error) {
      result.ok = false;
      std::snprintf(result.error, sizeof result.error, "%s", error.what());
    }
    writeAll(fds[1], &result, sizeof result);
    close(fds[1]);
    _exit(0);
  }
  close(fds[1]);
  // Parent: wait for the result; SIGKILL the child if even the alarm did not end it.
  const double killAfter = limitSeconds + 60.0 + limitSeconds / 4.0;
  CaseResult result;
  size_t got = 0;
  char* bytes = reinterpret_cast<char*>(&result);
  int status = 0;
  struct rusage usage {};
  bool killed = false;
  while (got < sizeof result) {
    fd_set readable;
    FD_ZERO(&readable);
    FD_SET(fds[0], &readable);
    struct timeval tick {
      1, 0
    };
    const int ready = select(fds[0] + 1, &readable, nullptr, nullptr, &tick);
    if (ready > 0) {
      const ssize_t n = read(fds[0], bytes + got, sizeof result - got);
      if (n <= 0) break;
      got += static_cast<size_t>(n);
    } else if (!killed && std::chrono::duration<double>(Clock::now() - start).count() > killAfter) {
      kill(pid, SIGKILL);
      killed = true;
    }
  }
  close(fds[0]);
  wait4(pid, &status, 0, &usage);
  measurement.wallSeconds = std::chrono::duration<double>(Clock::now() - start).count();
  measurement.peakKiB = usage.ru_maxrss;
  if (got != sizeof result) {
    if (WIFSIGNALED(status)) {
      const int sig = WTERMSIG(status);
      measurement.failure = sig == SIGALRM || (sig == SIGKILL && killed)
                                ? "timeout > " + std::to_string(limitSeconds) + " s (killed)"
                                : "killed by signal " + std::to_string(sig);
    } else {
      measurement.failure = "child exited without a result";
    }
    return measurement;
  }
  measurement.result = result;
  if (!result.ok) {
    measurement.failure = std::string("error: ") + result.error;
  } else if (result.cancelled) {
    measurement.failure = "timeout > " + std::to_string(limitSeconds) + " s (cancelled after " +
                          std::to_string(result.iterations) + " iterations)";
  }
  return measurement;
}

// ---------------------------------------------------------------------------------------------
// Report

std::string regionText(const Case& c) {
  return c.regionRings >= 0 ? std::to_string(c.regionRings) + " rings" : "full";
}

}  // namespace

int main(int argc, char** argv) {
  const Options options = parseOptions(argc, argv);
  std::vector<Case> cases;
  for (const Case& c : defaultCases(options.timeoutSeconds, options.beastTimeoutSeconds)) {
    if (!options.only.empty()) {
      const std::string label = caseLabel(c);
      bool match = false;
      for (const std::string& s : options.only) {
        match |= options.exact ? label == s : label.find(s) != std::string::npos;
      }
      if (!match) continue;
    }
    cases.push_back(c);
  }
  if (options.list) {
    for (const Case& c : cases) {
      std::printf("%s (timeout %d s, up to %d runs)\n", caseLabel(c).c_str(), c.timeoutSeconds,
                  std::min(c.repeat, options.repeat));
    }
    return 0;
  }

  std::string command = "bench_space";
  for (int a = 1; a < argc; ++a) command += std::string(" ") + argv[a];
  const std::time_t now = std::time(nullptr);
  char date[64];
  std::strftime(date, sizeof date, "%Y-%m-%d %H:%M %Z", std::localtime(&now));
  const char* threads = std::getenv("OMP_NUM_THREADS");
  std::printf("command: `%s`  \n", command.c_str());
  std::printf(
      "date: %s; cpu: %s; hardware threads: %u; OMP_NUM_THREADS=%s; repeats: up to %d (runs "
      "slower than %.0f s once); budget %.0f min\n\n",
      date, cpuModel().c_str(), std::thread::hardware_concurrency(), threads ? threads : "(unset)",
      options.repeat, options.repeatBelowSeconds, options.budgetMinutes);
  std::printf(
      "| case | V | F | system | mode | region | moved V | iters | conv | runs | mesh s | "
      "deform s best | deform s median | 1st iter s | s/iter | max MC err | max poly CR err | "
      "max constraint | pin err | peak RSS MiB |\n"
      "|---|---:|---:|---|---|---|---:|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|"
      "---:|---:|\n");
  std::fflush(stdout);

  const auto runStart = Clock::now();
  const double budget = 60.0 * options.budgetMinutes;
  std::vector<std::string> notes;
  for (const Case& c : cases) {
    const std::string label = caseLabel(c);
    const double left = budget - std::chrono::duration<double>(Clock::now() - runStart).count();
    const int runs = std::min(c.repeat, options.repeat);
    std::vector<Measurement> done;
    std::string failure;
    if (left < 60.0) {
      failure = "skipped: run budget spent";
    }
    for (int r = 0; r < runs && failure.empty(); ++r) {
      const double remaining =
          budget - std::chrono::duration<double>(Clock::now() - runStart).count();
      if (r > 0 && (done.back().result.deformSeconds > options.repeatBelowSeconds ||
                    remaining < 3.0 * done.back().wallSeconds + 60.0)) {
        break;
      }
      const int limit =
          static_cast<int>(std::max(1.0, std::min<double>(c.timeoutSeconds, remaining - 30.0)));
      std::fprintf(stderr, "bench_space: %s run %d/%d (limit %d s, %.0f s of budget left)\n",
                   label.c_str(), r + 1, runs, limit, remaining);
      done.push_back(measureInChild(c, options, limit));
      failure = done.back().failure;
      std::fprintf(stderr, "bench_space:   %.1f s wall, %d iterations, peak %.0f MiB%s%s\n",
                   done.back().wallSeconds, done.back().result.iterations,
                   done.back().peakKiB / 1024.0, failure.empty() ? "" : ", ", failure.c_str());
    }
    if (!failure.empty()) {
      const Measurement empty;
      const Measurement& last = done.empty() ? empty : done.back();
      const CaseResult& r = last.result;
      const bool partial = r.ok;  // cancelled by the wall-clock limit, with partial figures
      std::printf(
          "| %s | %s | %s | %s | %s | %s | %s | %s | no | %zu | %s | %s | | %s | %s | %s | %s | | "
          "| "
          "%s |\n",
          c.mesh.name.c_str(), r.vertices ? std::to_string(r.vertices).c_str() : "",
          r.faces ? std::to_string(r.faces).c_str() : "", systemName(c.system), modeName(c.mode),
          regionText(c).c_str(), partial ? std::to_string(r.freeVertices).c_str() : "",
          partial ? std::to_string(r.iterations).c_str() : "", done.size(),
          r.ok ? fixed("%.3f", r.meshSeconds).c_str() : "", failure.c_str(),
          partial && r.firstIterSeconds > 0 ? fixed("%.2f", r.firstIterSeconds).c_str() : "",
          partial && r.medianIterSeconds > 0 ? fixed("%.2f", r.medianIterSeconds).c_str() : "",
          partial ? fixed("%.2e", r.maxMetricConformal).c_str() : "",
          partial ? fixed("%.2e", r.maxPolygonCrossRatio).c_str() : "",
          done.empty() ? "" : fixed("%.0f", last.peakKiB / 1024.0).c_str());
      std::fflush(stdout);
      continue;
    }
    std::vector<double> build, deform;
    long peakKiB = 0;
    bool iterationsVary = false;
    for (const Measurement& m : done) {
      build.push_back(m.result.meshSeconds);
      deform.push_back(m.result.deformSeconds);
      peakKiB = std::max(peakKiB, m.peakKiB);
      iterationsVary |= m.result.iterations != done.front().result.iterations;
    }
    const CaseResult& first = done.front().result;
    if (first.systemUsed != static_cast<int>(c.system)) {
      notes.push_back(label + ": deform used another system than requested");
    }
    std::printf(
        "| %s | %lld | %lld | %s | %s | %s | %lld | %d%s | %s | %zu | %s | %s | %s | %s | %s | "
        "%s | %s | %s | %s | %.0f |\n",
        c.mesh.name.c_str(), static_cast<long long>(first.vertices),
        static_cast<long long>(first.faces), systemName(c.system), modeName(c.mode),
        regionText(c).c_str(), static_cast<long long>(first.freeVertices), first.iterations,
        iterationsVary ? " (varies)" : "", first.converged ? "yes" : "no", done.size(),
        fixed("%.3f", median(build)).c_str(),
        fixed("%.3f", *std::min_element(deform.begin(), deform.end())).c_str(),
        fixed("%.3f", median(deform)).c_str(), fixed("%.2f", first.firstIterSeconds).c_str(),
        fixed("%.2f", first.medianIterSeconds).c_str(),
        fixed("%.2e", first.maxMetricConformal).c_str(),
        fixed("%.2e", first.maxPolygonCrossRatio).c_str(),
        fixed("%.1e", first.maxConstraint).c_str(), fixed("%.1e", first.maxPinError).c_str(),
        peakKiB / 1024.0);
    std::fflush(stdout);
  }
  std::printf(
      "\nmesh s: PolygonMesh construction (median); deform s: DeformResult::seconds (best and "
      "median of the runs; everything inside deform(): problem set-up, pattern analysis, all "
      "iterations); 1st iter s: deform() start to the end of the first Gauss-Newton iteration "
      "(set-up + 1 iteration, first run); s/iter: median time between later iterations (first "
      "run; for ED MC it includes the set-up of the exact stage once); moved V: vertices that "
      "moved at all; max MC err: max |lcr_w/lcr_z - 1| over interior edges (measureDeformation); "
      "max poly CR err: largest change of a face cross-ratio (measureDeformation's "
      "polygonCrossRatio, 0 on triangle meshes); "
      "max constraint: DeformResult::maxConstraintError (relative); peak RSS: largest ru_maxrss "
      "of the forked child over the runs (whole process: program, input mesh, solve). A "
      "timed-out case shows the figures of its cancelled solve where it reached an iteration.\n");
  const double total = std::chrono::duration<double>(Clock::now() - runStart).count();
  std::printf("\ntotal wall time: %.1f min\n", total / 60.0);
  for (const std::string& note : notes) std::printf("\nnote: %s\n", note.c_str());
  return 0;
}
