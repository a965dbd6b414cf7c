// One factorisation and repeated forward and back substitutions of the default sparse Cholesky
// back end on generated mesh-like normal matrices: a grid of nodes of k reals, each coupled to
// its right, lower and diagonal neighbours by a random k x k block, made diagonally dominant.
// An open grid is a planar mesh; a periodic one (a torus) has the larger separators of a closed
// surface. A chord step of a drag is mostly one such solve. Then the solves'
// median while a second factor of the same matrix is factorised on another thread, and that
// factorisation's seconds (what a drag that refactorises in the background would see); then the
// median single-precision solve (SparseCholesky::solveSingle, a drag's chord steps) and the first
// one, which rounds the factor.
//
//   build/bin/bench_solve [--repeat N] [--cases open:150:4,torus:70:7,torus:35:8]
#include <algorithm>
#include <atomic>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <random>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

#include "moebius/solver.h"

namespace {

struct Case {
  bool periodic;
  int side;   // nodes per side
  int reals;  // unknowns per node
};

moebius::SparseMatrix gridNormalMatrix(const Case& c) {
  std::mt19937 random(5);
  std::uniform_real_distribution<double> uniform(-1.0, 1.0);
  const int k = c.reals, side = c.side, n = k * side * side;
  std::vector<Eigen::Triplet<double, int>> entries;
  moebius::Vector rowSum = moebius::Vector::Zero(n);
  auto couple = [&](int a, int b) {
    if (a > b) std::swap(a, b);
    for (int r = 0; r < k; ++r) {
      for (int col = 0; col < k; ++col) {
        const double value = uniform(random);
        entries.emplace_back(k * b + r, k * a + col, value);
        rowSum[k * a + col] += std::abs(value);
        rowSum[k * b + r] += std::abs(value);
      }
    }
  };
  auto node = [&](int i, int j) { return ((i + side) % side) * side + (j + side) % side; };
  for (int i = 0; i < side; ++i) {
    for (int j = 0; j < side; ++j) {
      const bool right = c.periodic || j + 1 < side, down = c.periodic || i + 1 < side;
      if (right) couple(node(i, j), node(i, j + 1));
      if (down) couple(node(i, j), node(i + 1, j));
      if (right && down) couple(node(i, j), node(i + 1, j + 1));
    }
  }
  for (int d = 0; d < n; ++d) entries.emplace_back(d, d, rowSum[d] + 1.0);
  moebius::SparseMatrix lower(n, n);
  lower.setFromTriplets(entries.begin(), entries.end());
  return lower;
}

double since(std::chrono::steady_clock::time_point start) {
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
}

std::vector<Case> parseCases(const std::string& text) {
  std::vector<Case> cases;
  std::stringstream list(text);
  std::string item;
  while (std::getline(list, item, ',')) {
    Case c{};
    char kind[16] = {0};
    if (std::sscanf(item.c_str(), "%15[a-z]:%d:%d", kind, &c.side, &c.reals) != 3 ||
        (std::string(kind) != "open" && std::string(kind) != "torus") || c.side < 2 ||
        c.reals < 1) {
      std::fprintf(stderr, "bench_solve: bad case '%s' (open|torus:SIDE:REALS)\n", item.c_str());
      std::exit(2);
    }
    c.periodic = std::string(kind) == "torus";
    cases.push_back(c);
  }
  return cases;
}

}  // namespace

int main(int argc, char** argv) {
  int repeat = 20;
  std::string caseList = "open:150:4,torus:70:7,torus:35:8";
  for (int a = 1; a < argc; ++a) {
    const std::string arg = argv[a];
    if (arg == "--repeat" && a + 1 < argc) {
      repeat = std::max(1, std::atoi(argv[++a]));
    } else if (arg == "--cases" && a + 1 < argc) {
      caseList = argv[++a];
    } else {
      std::fprintf(stderr, "usage: bench_solve [--repeat N] [--cases open|torus:SIDE:REALS,...]\n");
      return 2;
    }
  }
  std::printf("back end %s, %d solves each\n", moebius::makeDefaultCholesky()->name(), repeat);
  std::printf("%-14s %9s %10s %12s %14s %16s %17s %18s %19s %15s\n", "case", "unknowns",
              "analyse_s", "factorise_s", "solve_best_ms", "solve_median_ms", "beside_median_ms",
              "factorise_beside_s", "single_median_ms", "first_single_ms");
  for (const Case& c : parseCases(caseList)) {
    const moebius::SparseMatrix lower = gridNormalMatrix(c);
    auto factor = moebius::makeDefaultCholesky();
    auto start = std::chrono::steady_clock::now();
    factor->analyzePattern(lower);
    const double analyse = since(start);
    start = std::chrono::steady_clock::now();
    if (!factor->factorize(lower)) {
      std::fprintf(stderr, "bench_solve: the matrix did not factorise\n");
      return 1;
    }
    const double factorise = since(start);
    const moebius::Vector rhs = moebius::Vector::Ones(lower.rows());
    std::vector<double> solves;
    moebius::Vector x;
    for (int r = 0; r < repeat; ++r) {
      start = std::chrono::steady_clock::now();
      x = factor->solve(rhs);
      solves.push_back(since(start) * 1e3);
    }
    const double residual = (moebius::SparseMatrix(lower.selfadjointView<Eigen::Lower>()) * x - rhs)
                                .lpNorm<Eigen::Infinity>();
    std::sort(solves.begin(), solves.end());
    auto second = moebius::makeDefaultCholesky();
    second->analyzePattern(lower);
    std::atomic<bool> factorised{false};
    double factoriseBeside = 0.0;
    std::thread background([&] {
      const auto begin = std::chrono::steady_clock::now();
      second->factorize(lower);
      factoriseBeside = since(begin);
      factorised = true;
    });
    std::vector<double> beside;
    do {
      start = std::chrono::steady_clock::now();
      x = factor->solve(rhs);
      beside.push_back(since(start) * 1e3);
    } while (!factorised);
    background.join();
    std::sort(beside.begin(), beside.end());
    // Last: the first single-precision solve rounds the factor in place for good.
    start = std::chrono::steady_clock::now();
    factor->solveSingle(rhs);
    const double rounding = since(start) * 1e3;
    std::vector<double> singles;
    for (int r = 0; r < repeat; ++r) {
      start = std::chrono::steady_clock::now();
      factor->solveSingle(rhs);
      singles.push_back(since(start) * 1e3);
    }
    std::sort(singles.begin(), singles.end());
    const std::string label = std::string(c.periodic ? "torus" : "open") + ":" +
                              std::to_string(c.side) + ":" + std::to_string(c.reals);
    std::printf(
        "%-14s %9ld %10.3f %12.3f %14.2f %16.2f %17.2f %18.3f %19.2f %15.2f   (residual %.1e)\n",
        label.c_str(), static_cast<long>(lower.rows()), analyse, factorise, solves.front(),
        solves[solves.size() / 2], beside[beside.size() / 2], factoriseBeside,
        singles[singles.size() / 2], rounding, residual);
  }
  return 0;
}
