// Interpolation benchmark: pairs made by the project's own deformation (woody_pull, spot_pull,
// cheburashka, beast_pull), timed for the extraction (once per pair) and for each t, with the
// conformal quality of the in-betweens against M0.
//
//   build/bin/bench_interpolate [--shared ../shared] [--only woody,spot] [--ts 0,0.5,1,1.5]
//                               [--mc] [--beast-rings 30]
//
// Prints one line per pair and t. The deformation that makes a pair is not part of the timings.
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <string>
#include <vector>

#include "bench_support.h"
#include "moebius/deform.h"
#include "moebius/interpolate.h"
#include "moebius/io.h"
#include "moebius/measures.h"
#include "space_cases.h"

namespace {

using moebius::Dimension;
using moebius::Index;

struct Pair {
  std::string name;
  moebius::ObjMesh rest;
  std::vector<moebius::Pin> pins;
  int regionRings = -1;
};

double seconds(std::chrono::steady_clock::time_point since) {
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - since).count();
}

bool selected(const std::vector<std::string>& only, const std::string& name) {
  if (only.empty()) return true;
  for (const std::string& o : only) {
    if (name.find(o) != std::string::npos) return true;
  }
  return false;
}

}  // namespace

int main(int argc, char** argv) {
  std::string shared = "../shared";
  std::vector<std::string> only;
  std::vector<double> ts{0.0, 0.25, 0.5, 0.75, 1.0, -0.5, 1.5};
  bool mc = false;
  int beastRings = 30;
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
    } else if (arg == "--ts") {
      ts.clear();
      for (const std::string& t : moebius_bench::splitList(value()))
        ts.push_back(std::atof(t.c_str()));
    } else if (arg == "--mc") {
      mc = true;
    } else if (arg == "--beast-rings") {
      beastRings = std::atoi(value().c_str());
    } else {
      std::fprintf(stderr, "unknown option %s\n", arg.c_str());
      return 2;
    }
  }
  const std::string meshes = shared + "/meshes/", cases = shared + "/cases/";
  std::vector<Pair> pairs;
  try {
    if (selected(only, "woody")) {
      pairs.push_back({"woody_pull", moebius::readObj(meshes + "woody.obj"),
                       moebius::readPins(cases + "woody_pull.csv")});
    }
    if (selected(only, "spot")) {
      pairs.push_back({"spot_pull", moebius::readObj(meshes + "spot.obj"),
                       moebius::readPins(cases + "spot_pull.csv")});
    }
    if (selected(only, "cheburashka")) {
      Pair p{"cheburashka", moebius::readObj(meshes + "cheburashka.obj"), {}};
      p.pins = moebius_bench::cheburashkaPins(p.rest.positions);
      pairs.push_back(p);
    }
    if (selected(only, "beast") && !mc) {
      pairs.push_back({"beast_pull", moebius::readObj(meshes + "beast.obj"),
                       moebius::readPins(cases + "beast_pull.csv"), beastRings});
    }
  } catch (const moebius::Error& error) {
    std::fprintf(stderr, "%s\n", error.what());
    return 2;
  }
  std::printf("cpu: %s\nmode: %s\n", moebius_bench::cpuModel().c_str(), mc ? "exact MC" : "free");
  std::printf("%-12s %7s %6s %9s %5s | %6s %8s %5s %4s %10s %10s\n", "pair", "faces", "dim",
              "extract_s", "it", "t", "solve_s", "it", "ok", "max_mc_err", "max_qc");
  for (const Pair& pair : pairs) {
    const moebius::PolygonMesh mesh(pair.rest.positions, pair.rest.faces);
    moebius::DeformOptions deformOptions;
    deformOptions.regionRings = pair.regionRings;
    const moebius::DeformResult pose = moebius::deform(mesh, pair.pins, deformOptions);
    if (!pose.converged) {
      std::printf("%-12s the deformation that makes the pair did not converge\n",
                  pair.name.c_str());
      continue;
    }
    moebius::InterpolationOptions options;
    options.metricConformal = mc;
    const auto start = std::chrono::steady_clock::now();
    moebius::Interpolator interpolator(mesh, pose.positions, options);
    const double extraction = seconds(start);
    for (double t : ts) {
      const moebius::InterpolationResult r = interpolator.at(t);
      const moebius::DeformationMeasures m = moebius::measureDeformation(mesh, r.positions);
      std::printf("%-12s %7ld %6s %9.3f %5d | %6.2f %8.3f %5d %4s %10.2e %10.4f\n",
                  pair.name.c_str(), static_cast<long>(mesh.numFaces()),
                  interpolator.dimension() == Dimension::Planar ? "2d" : "3d", extraction,
                  interpolator.extractionIterations(), t, r.seconds, r.iterations,
                  r.converged ? "yes" : "no",
                  m.metricConformal.size() ? m.metricConformal.maxCoeff() : 0.0,
                  m.quasiconformal.maxCoeff());
      std::fflush(stdout);
    }
  }
  return 0;
}
