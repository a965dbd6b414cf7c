// Planar deformation benchmark (issue 2): AMAP, exact MC and exact IAP on woody_pull and on
// generated planar meshes, timed per case with the peak memory of that case alone.
//
// Every (mesh, mode, repetition) runs in a forked child that loads or generates its own mesh,
// so the parent stays small and each peak RSS (ru_maxrss of the child) belongs to one case.
#include <sys/resource.h>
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
#include <sstream>
#include <string>
#include <thread>
#include <vector>

#include "bench_support.h"
#include "moebius/deform.h"
#include "moebius/measures.h"
#include "moebius/mesh.h"
#include "moebius/types.h"
#include "planar_cases.h"

namespace {

using moebius_bench::cpuModel;
using moebius_bench::fixed;
using moebius_bench::median;
using moebius_bench::procStatusKiB;
using moebius_bench::splitList;
using moebius_bench::writeAll;

using moebius::Index;
using Clock = std::chrono::steady_clock;
using moebius_bench::CaseInput;

struct Options {
  std::vector<Index> sizes{1000, 4500, 20000, 100000};
  std::vector<moebius::DeformMode> modes{moebius::DeformMode::Amap,
                                         moebius::DeformMode::MetricConformal,
                                         moebius::DeformMode::IntersectionAngle};
  int repeat = 3;
  std::string shared = "../shared";
  Index maxFacesExact = 20000;  // negative: no limit
  std::string generator = "disc";
  int maxIterations = 200;
  int timeoutSeconds = 1800;
  bool woody = true;
};

struct MeshSpec {
  std::string name;
  bool isWoody = false;
  Index faces = 0;  // requested, for generated meshes
};

// What a child reports through its pipe; plain data so it can be written in one go.
struct CaseResult {
  bool ok = false;
  char error[240] = {};
  Index vertices = 0, faces = 0;
  double loadSeconds = 0.0;    // read the OBJ and pins, or generate the mesh and pins
  double meshSeconds = 0.0;    // PolygonMesh construction (topology and validation)
  double deformSeconds = 0.0;  // DeformResult::seconds
  int iterations = 0;
  bool converged = false;
  double maxMetricConformal = 0.0;
  double maxIntersectionAngle = 0.0;
  double maxPinError = 0.0;
  Index flippedFaces = -1;
  long rssBeforeDeformKiB = 0;
};

struct Measurement {
  CaseResult result;
  long peakKiB = 0;
  std::string failure;  // empty when the child reported a result
};

const char* modeName(moebius::DeformMode mode) {
  switch (mode) {
    case moebius::DeformMode::Amap:
      return "amap";
    case moebius::DeformMode::MetricConformal:
      return "mc";
    case moebius::DeformMode::IntersectionAngle:
      return "iap";
  }
  return "?";
}

[[noreturn]] void usageError(const std::string& message) {
  std::fprintf(stderr,
               "bench_planar: %s\n"
               "usage: bench_planar [--sizes 1000,4500,20000,100000] [--modes amap,mc,iap]\n"
               "       [--repeat N] [--shared DIR] [--max-faces-exact N (-1: no limit)]\n"
               "       [--generator disc|delaunay] [--max-iters N] [--timeout SECONDS] "
               "[--no-woody]\n",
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
      if (arg == "--sizes") {
        options.sizes.clear();
        for (const std::string& s : splitList(value())) options.sizes.push_back(std::stoll(s));
      } else if (arg == "--modes") {
        options.modes.clear();
        for (const std::string& m : splitList(value())) {
          if (m == "amap") {
            options.modes.push_back(moebius::DeformMode::Amap);
          } else if (m == "mc") {
            options.modes.push_back(moebius::DeformMode::MetricConformal);
          } else if (m == "iap") {
            options.modes.push_back(moebius::DeformMode::IntersectionAngle);
          } else {
            usageError("unknown mode " + m);
          }
        }
      } else if (arg == "--repeat") {
        options.repeat = std::stoi(value());
      } else if (arg == "--shared") {
        options.shared = value();
      } else if (arg == "--max-faces-exact") {
        options.maxFacesExact = std::stoll(value());
      } else if (arg == "--generator") {
        options.generator = value();
        if (options.generator != "delaunay" && options.generator != "disc") {
          usageError("unknown generator " + options.generator);
        }
      } else if (arg == "--max-iters") {
        options.maxIterations = std::stoi(value());
      } else if (arg == "--timeout") {
        options.timeoutSeconds = std::stoi(value());
      } else if (arg == "--no-woody") {
        options.woody = false;
      } else {
        usageError("unknown argument " + arg);
      }
    } catch (const std::logic_error&) {
      usageError("bad value for " + arg);
    }
  }
  if (options.repeat < 1) usageError("--repeat must be at least 1");
  return options;
}

CaseInput loadCase(const MeshSpec& spec, const Options& options) {
  return spec.isWoody ? moebius_bench::woodyCase(options.shared)
                      : moebius_bench::generatedCase(options.generator, spec.faces);
}

CaseResult runCase(const MeshSpec& spec, moebius::DeformMode mode, const Options& options) {
  CaseResult result;
  const auto loadStart = Clock::now();
  const CaseInput input = loadCase(spec, options);
  const auto meshStart = Clock::now();
  const moebius::PolygonMesh mesh(input.positions, input.faces);
  const auto meshEnd = Clock::now();
  result.loadSeconds = std::chrono::duration<double>(meshStart - loadStart).count();
  result.meshSeconds = std::chrono::duration<double>(meshEnd - meshStart).count();
  result.vertices = mesh.numVertices();
  result.faces = mesh.numFaces();

  moebius::DeformOptions deformOptions;
  deformOptions.mode = mode;
  deformOptions.dimension = moebius::Dimension::Planar;
  deformOptions.maxIterations = options.maxIterations;
  result.rssBeforeDeformKiB = procStatusKiB("VmRSS");
  const moebius::DeformResult deformed = moebius::deform(mesh, input.pins, deformOptions);
  result.deformSeconds = deformed.seconds;
  result.iterations = deformed.iterations;
  result.converged = deformed.converged;
  result.maxPinError = deformed.maxPinError;

  const moebius::DeformationMeasures measures =
      moebius::measureDeformation(mesh, deformed.positions);
  result.maxMetricConformal =
      measures.metricConformal.size() ? measures.metricConformal.maxCoeff() : 0.0;
  result.maxIntersectionAngle =
      measures.intersectionAngle.size() ? measures.intersectionAngle.maxCoeff() : 0.0;
  result.flippedFaces = measures.flippedFaces;
  result.ok = true;
  return result;
}

Measurement measureInChild(const MeshSpec& spec, moebius::DeformMode mode, const Options& options) {
  Measurement measurement;
  int fds[2];
  if (pipe(fds) != 0) {
    measurement.failure = "pipe failed";
    return measurement;
  }
  std::fflush(nullptr);
  const pid_t pid = fork();
  if (pid < 0) {
    measurement.failure = "fork failed";
    return measurement;
  }
  if (pid == 0) {
    close(fds[0]);
    // The default SIGALRM action ends a runaway case; the parent reports it as a timeout.
    alarm(static_cast<unsigned>(options.timeoutSeconds));
    CaseResult result;
    try {
      result = runCase(spec, mode, options);
    } catch (const std::exception& error) {
      result.ok = false;
      std::snprintf(result.error, sizeof result.error, "%s", error.what());
    }
    writeAll(fds[1], &result, sizeof result);
    close(fds[1]);
    _exit(0);
  }
  close(fds[1]);
  CaseResult result;
  size_t got = 0;
  char* bytes = reinterpret_cast<char*>(&result);
  while (got < sizeof result) {
    const ssize_t n = read(fds[0], bytes + got, sizeof result - got);
    if (n <= 0) break;
    got += static_cast<size_t>(n);
  }
  close(fds[0]);
  int status = 0;
  struct rusage usage {};
  wait4(pid, &status, 0, &usage);
  measurement.peakKiB = usage.ru_maxrss;
  if (got != sizeof result) {
    if (WIFSIGNALED(status)) {
      measurement.failure = WTERMSIG(status) == SIGALRM
                                ? "timeout after " + std::to_string(options.timeoutSeconds) + " s"
                                : "killed by signal " + std::to_string(WTERMSIG(status));
    } else {
      measurement.failure = "child exited without a result";
    }
    return measurement;
  }
  measurement.result = result;
  if (!result.ok) measurement.failure = std::string("error: ") + result.error;
  return measurement;
}

}  // namespace

int main(int argc, char** argv) {
  const Options options = parseOptions(argc, argv);

  std::vector<MeshSpec> specs;
  std::vector<std::string> notes;
  if (options.woody) {
    const std::string obj = options.shared + "/meshes/woody.obj";
    const std::string pins = options.shared + "/cases/woody_pull.csv";
    if (std::ifstream(obj).good() && std::ifstream(pins).good()) {
      specs.push_back({"woody_pull", true, 0});
    } else {
      notes.push_back("woody skipped: " + obj + " or " + pins + " not found");
      std::fprintf(stderr, "bench_planar: %s\n", notes.back().c_str());
    }
  }
  for (Index faces : options.sizes) {
    specs.push_back({options.generator + "_" + std::to_string(faces), false, faces});
  }

  std::string command = "bench_planar";
  for (int a = 1; a < argc; ++a) command += std::string(" ") + argv[a];
  const std::time_t now = std::time(nullptr);
  char date[64];
  std::strftime(date, sizeof date, "%Y-%m-%d %H:%M %Z", std::localtime(&now));
  const char* threads = std::getenv("OMP_NUM_THREADS");
  std::printf("command: `%s`  \n", command.c_str());
  std::printf("date: %s; cpu: %s; hardware threads: %u; OMP_NUM_THREADS=%s; repeats: %d\n\n", date,
              cpuModel().c_str(), std::thread::hardware_concurrency(),
              threads ? threads : "(unset)", options.repeat);
  std::printf(
      "| mesh | V | F | mode | iters | conv | load s | mesh s | deform s best | deform s median "
      "| ms/iter | max MC err | max IAP err | pin err | flipped | RSS before deform MiB | peak RSS "
      "MiB |\n"
      "|---|---:|---:|---|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|\n");
  std::fflush(stdout);

  for (const MeshSpec& spec : specs) {
    for (moebius::DeformMode mode : options.modes) {
      const bool exact = mode != moebius::DeformMode::Amap;
      if (exact && !spec.isWoody && options.maxFacesExact >= 0 &&
          spec.faces > options.maxFacesExact) {
        std::printf(
            "| %s | | ~%lld | %s | skipped: F > --max-faces-exact %lld | | | | | | | | | "
            "| | | |\n",
            spec.name.c_str(), static_cast<long long>(spec.faces), modeName(mode),
            static_cast<long long>(options.maxFacesExact));
        std::fflush(stdout);
        continue;
      }
      std::vector<Measurement> runs;
      std::string failure;
      for (int r = 0; r < options.repeat && failure.empty(); ++r) {
        std::fprintf(stderr, "bench_planar: %s %s run %d/%d\n", spec.name.c_str(), modeName(mode),
                     r + 1, options.repeat);
        runs.push_back(measureInChild(spec, mode, options));
        failure = runs.back().failure;
      }
      if (!failure.empty()) {
        const Measurement& last = runs.back();
        std::printf("| %s | %lld | %lld | %s | failed: %s | | | | | | | | | | | | %.0f |\n",
                    spec.name.c_str(), static_cast<long long>(last.result.vertices),
                    static_cast<long long>(last.result.faces), modeName(mode), failure.c_str(),
                    last.peakKiB / 1024.0);
        std::fflush(stdout);
        continue;
      }
      std::vector<double> load, build, deform;
      long peakKiB = 0;
      bool iterationsVary = false;
      for (const Measurement& m : runs) {
        load.push_back(m.result.loadSeconds);
        build.push_back(m.result.meshSeconds);
        deform.push_back(m.result.deformSeconds);
        peakKiB = std::max(peakKiB, m.peakKiB);
        iterationsVary |= m.result.iterations != runs.front().result.iterations;
      }
      const CaseResult& first = runs.front().result;
      const double deformMedian = median(deform);
      std::printf(
          "| %s | %lld | %lld | %s | %d%s | %s | %s | %s | %s | %s | %s | %s | %s | %s | %lld | "
          "%.0f | %.0f |\n",
          spec.name.c_str(), static_cast<long long>(first.vertices),
          static_cast<long long>(first.faces), modeName(mode), first.iterations,
          iterationsVary ? " (varies)" : "", first.converged ? "yes" : "no",
          fixed("%.4f", median(load)).c_str(), fixed("%.4f", median(build)).c_str(),
          fixed("%.4f", *std::min_element(deform.begin(), deform.end())).c_str(),
          fixed("%.4f", deformMedian).c_str(),
          fixed("%.2f", 1000.0 * deformMedian / std::max(1, first.iterations)).c_str(),
          fixed("%.2e", first.maxMetricConformal).c_str(),
          fixed("%.2e", first.maxIntersectionAngle).c_str(),
          fixed("%.1e", first.maxPinError).c_str(), static_cast<long long>(first.flippedFaces),
          first.rssBeforeDeformKiB / 1024.0, peakKiB / 1024.0);
      std::fflush(stdout);
    }
  }
  std::printf(
      "\nload s: read OBJ + pins or generate mesh + pins; mesh s: PolygonMesh construction; "
      "deform s: DeformResult::seconds (median and best of the repeats); ms/iter: median deform "
      "s / iterations; errors from measureDeformation (MC: max |lcr_w/lcr_z - 1|, IAP: max "
      "angle change in rad); peak RSS: largest ru_maxrss of the forked child over the repeats "
      "(whole process: program, input mesh, solve).\n");
  for (const std::string& note : notes) std::printf("\nnote: %s\n", note.c_str());
  return 0;
}
