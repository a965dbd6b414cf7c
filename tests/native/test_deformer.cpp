// The persistent Deformer: warm starts, budgets, and equality with a cold deform().
#include <gtest/gtest.h>

#include <algorithm>
#include <chrono>
#include <random>
#include <string>
#include <thread>
#include <utility>

#include "moebius/deform.h"
#include "moebius/generate.h"
#include "moebius/io.h"
#include "test_support.h"

namespace moebius {
namespace {

using testing::maxDistance;
using testing::sizeOf;

struct Scene {
  GeneratedMesh mesh;
  std::vector<Pin> pins;
  Vector3 handleMove;
};

Scene planarScene() {
  Scene s{disc(6), {}, Vector3(0.35, 0.25, 0.0)};
  const Index V = s.mesh.positions.rows();
  for (Index v : {Index(0), V - 10, V - 1})
    s.pins.push_back({v, s.mesh.positions.row(v).transpose()});
  return s;
}

Scene spaceScene() {
  Scene s{uvSphere(10, 16), {}, Vector3(0.3, 0.1, 0.4)};
  const Index V = s.mesh.positions.rows();
  for (Index v : {Index(0), V / 2, V - 1})
    s.pins.push_back({v, s.mesh.positions.row(v).transpose()});
  return s;
}

// A drag of the last pin in `steps` small moves; returns the targets of the last step.
std::vector<Vector3> dragTargets(const Scene& s, int step, int steps) {
  std::vector<Vector3> targets;
  for (const Pin& pin : s.pins) targets.push_back(pin.target);
  targets.back() += s.handleMove * (static_cast<double>(step) / steps);
  return targets;
}

std::vector<Pin> withTargets(std::vector<Pin> pins, const std::vector<Vector3>& targets) {
  for (size_t p = 0; p < pins.size(); ++p) pins[p].target = targets[p];
  return pins;
}

// Calls of `slice` until one is not stopped by its budget or `cap` iterations are spent: the
// last call's result and the iterations of all.
std::pair<DeformResult, int> solveInSlices(Deformer& deformer, const SolveBudget& slice, int cap) {
  DeformResult r;
  int total = 0;
  do {
    r = deformer.solve(slice);
    total += r.iterations;
  } while (r.budgetExhausted && total < cap);
  return {r, total};
}

TEST(DeformerTest, DragThenReleaseEqualsAColdSolve) {
  for (bool planar : {true, false}) {
    for (DeformMode mode : {DeformMode::Amap, DeformMode::MetricConformal}) {
      const Scene s = planar ? planarScene() : spaceScene();
      const PolygonMesh mesh(s.mesh.positions, s.mesh.faces);
      DeformOptions options;
      options.mode = mode;
      Deformer deformer(mesh, s.pins, options);
      SolveBudget drag;
      drag.maxIterations = 3;
      drag.exactStage = false;
      const int steps = 12;
      for (int step = 1; step <= steps; ++step) {
        const DeformResult preview = deformer.solve(dragTargets(s, step, steps), drag);
        EXPECT_LE(preview.iterations, 3);
        EXPECT_LT(preview.maxPinError, 1e-12);
      }
      const std::vector<Vector3> last = dragTargets(s, steps, steps);
      const DeformResult released = deformer.solve(last);
      ASSERT_TRUE(released.converged) << planar << " " << static_cast<int>(mode);
      const DeformResult cold = deform(mesh, withTargets(s.pins, last), options);
      ASSERT_TRUE(cold.converged);
      EXPECT_LT(maxDistance(released.positions, cold.positions), 1e-8 * sizeOf(cold.positions))
          << planar << " " << static_cast<int>(mode);
    }
  }
}

// A cold solve after a drag takes deform()'s path: the same result bit for bit, in one call or
// in budgets whose first call is the cold one.
TEST(DeformerTest, AColdSolveAfterADragEqualsDeformBitForBit) {
  for (bool planar : {true, false}) {
    const Scene s = planar ? planarScene() : spaceScene();
    const PolygonMesh mesh(s.mesh.positions, s.mesh.faces);
    DeformOptions options;
    options.mode = DeformMode::MetricConformal;
    const std::vector<Vector3> last = dragTargets(s, 5, 5);
    const DeformResult cold = deform(mesh, withTargets(s.pins, last), options);
    ASSERT_TRUE(cold.converged);
    for (int slice : {0, 3}) {
      Deformer deformer(mesh, s.pins, options);
      SolveBudget drag;
      drag.maxIterations = 2;
      drag.exactStage = false;
      drag.chordSteps = true;
      for (int step = 1; step <= 5; ++step) deformer.solve(dragTargets(s, step, 5), drag);
      SolveBudget release;
      release.cold = true;
      release.maxIterations = slice;
      DeformResult r = deformer.solve(last, release);
      int total = r.iterations;
      release.cold = false;
      while (!r.converged && r.budgetExhausted && total < options.maxIterations) {
        r = deformer.solve(release);
        total += r.iterations;
      }
      ASSERT_TRUE(r.converged) << planar << " slices of " << slice;
      EXPECT_EQ(total, cold.iterations) << planar << " slices of " << slice;
      EXPECT_EQ(maxDistance(r.positions, cold.positions), 0.0) << planar << " slices of " << slice;
    }
  }
}

TEST(DeformerTest, BudgetsReturnTheBestIterateAndLaterCallsContinue) {
  const Scene s = spaceScene();
  const PolygonMesh mesh(s.mesh.positions, s.mesh.faces);
  Deformer deformer(mesh, s.pins);
  SolveBudget one;
  one.maxIterations = 1;
  const std::vector<Vector3> targets = dragTargets(s, 1, 1);
  DeformResult r = deformer.solve(targets, one);
  EXPECT_FALSE(r.converged);
  EXPECT_TRUE(r.budgetExhausted);
  EXPECT_FALSE(r.cancelled);
  EXPECT_EQ(r.iterations, 1);
  EXPECT_TRUE(r.positions.allFinite());
  int calls = 1;
  while (!r.converged && calls < 100) {
    r = deformer.solve(one);
    ++calls;
  }
  ASSERT_TRUE(r.converged);
  EXPECT_GT(calls, 2);
  const DeformResult cold = deform(mesh, withTargets(s.pins, targets));
  EXPECT_LT(maxDistance(r.positions, cold.positions), 1e-8 * sizeOf(cold.positions));

  SolveBudget instant;
  instant.maxSeconds = 1e-9;
  Deformer timed(mesh, s.pins);
  const DeformResult t = timed.solve(targets, instant);
  EXPECT_TRUE(t.budgetExhausted);
  EXPECT_FALSE(t.cancelled);
  EXPECT_EQ(t.iterations, 1);  // the iteration that passed the deadline is kept
}

// A time budget stops after the iteration that passes it, or before one that would pass it if
// it took as long as the last: iterations of 40 ms (a progress callback that sleeps) and a
// budget of 70 ms give one iteration, where waiting for the deadline to pass would give two.
TEST(DeformerTest, ATimeBudgetStopsBeforeAnIterationThatWouldPassIt) {
  const Scene s = spaceScene();
  const PolygonMesh mesh(s.mesh.positions, s.mesh.faces);
  DeformOptions options;
  options.progress = [](const IterationReport&) {
    std::this_thread::sleep_for(std::chrono::milliseconds(40));
    return true;
  };
  Deformer deformer(mesh, s.pins, options);
  SolveBudget budget;
  budget.maxSeconds = 0.07;
  const DeformResult first = deformer.solve(dragTargets(s, 1, 1), budget);
  EXPECT_EQ(first.iterations, 1);
  EXPECT_TRUE(first.budgetExhausted);
  EXPECT_FALSE(first.cancelled);
  // A budget the iterations fit: they all run.
  budget.maxSeconds = 30.0;
  budget.maxIterations = 2;
  EXPECT_EQ(deformer.solve(budget).iterations, 2);
}

// Budgets that end inside a constrained stage (the exact MC/IAP stages; CV, whose compatibility
// is a hard constraint) leave it to the next call with the same targets, which goes on with the
// same energy weight: calls of a few iterations each reach the cold solve's result.
TEST(DeformerTest, BudgetedConstrainedStagesContinueToTheColdResult) {
  struct Case {
    std::string name;
    GeneratedMesh mesh;
    DeformMode mode;
    SpaceSystem system;
  };
  const std::vector<Case> cases{
      {"planar mc", planarScene().mesh, DeformMode::MetricConformal, SpaceSystem::Auto},
      {"planar iap", planarScene().mesh, DeformMode::IntersectionAngle, SpaceSystem::Auto},
      {"space ed mc", spaceScene().mesh, DeformMode::MetricConformal, SpaceSystem::EdgeDeviation},
      {"space cv amap", spaceScene().mesh, DeformMode::Amap, SpaceSystem::CornerVariables}};
  for (const Case& c : cases) {
    const Scene s = c.name.rfind("planar", 0) == 0 ? planarScene() : spaceScene();
    const PolygonMesh mesh(s.mesh.positions, s.mesh.faces);
    DeformOptions options;
    options.mode = c.mode;
    options.system = c.system;
    const std::vector<Vector3> targets = dragTargets(s, 1, 1);
    const DeformResult cold = deform(mesh, withTargets(s.pins, targets), options);
    ASSERT_TRUE(cold.converged) << c.name;
    // A budget of 1 ends the AMAP stage on the iteration that converges it, with none left
    // for the exact stage: the next call must start that stage, not redo the converged one.
    // A time budget that every iteration passes (1 ns) stops each call after one, by
    // cancelling from the progress callback: the same as an iteration budget of 1.
    for (int iterations : {1, 3, 0}) {
      Deformer deformer(mesh, s.pins, options);
      SolveBudget few;
      few.maxIterations = iterations > 0 ? iterations : -1;
      if (iterations == 0) few.maxSeconds = 1e-9;
      DeformResult r = deformer.solve(targets, few);
      int calls = 1, total = r.iterations;
      while (!r.converged && calls < 300) {
        EXPECT_LE(r.iterations, std::max(iterations, 1)) << c.name;
        r = deformer.solve(few);
        total += r.iterations;
        ++calls;
      }
      ASSERT_TRUE(r.converged) << c.name << " after " << calls << " calls of " << iterations;
      EXPECT_GT(calls, 3) << c.name;
      EXPECT_EQ(total, cold.iterations) << c.name << ", budgets of " << iterations;
      EXPECT_LT(maxDistance(r.positions, cold.positions), 1e-8 * sizeOf(cold.positions))
          << c.name << ", budgets of " << iterations;
    }
  }
}

// Targets no MC map meets (every vertex pinned, jittered): the exact stage stalls at the
// smallest alpha. Budgets of one iteration must find the stall where a cold solve does, not
// run on to the iteration limit.
TEST(DeformerTest, BudgetedSolvesStallWhereAColdSolveStalls) {
  const GeneratedMesh disc = moebius::disc(4);
  const PolygonMesh mesh(disc.positions, disc.faces);
  std::mt19937 random(5);
  std::uniform_real_distribution<double> jitter(-0.01, 0.01);
  std::vector<Pin> pins;
  for (Index v = 0; v < mesh.numVertices(); ++v) {
    pins.push_back(
        {v, disc.positions.row(v).transpose() + Vector3(jitter(random), jitter(random), 0.0)});
  }
  DeformOptions options;
  options.mode = DeformMode::MetricConformal;
  const DeformResult cold = deform(mesh, pins, options);
  ASSERT_FALSE(cold.converged);
  ASSERT_LT(cold.iterations, options.maxIterations);
  Deformer deformer(mesh, pins, options);
  SolveBudget one;
  one.maxIterations = 1;
  const auto [r, total] = solveInSlices(deformer, one, 2 * options.maxIterations);
  EXPECT_FALSE(r.converged);
  EXPECT_EQ(total, cold.iterations);
  EXPECT_LT(maxDistance(r.positions, cold.positions), 1e-12 * sizeOf(cold.positions));
  // A stall is a final answer: it names the worst edge, as the cold solve does.
  ASSERT_GE(cold.worstEdge[0], 0);
  EXPECT_EQ(r.worstEdge[0], cold.worstEdge[0]);
  EXPECT_EQ(r.worstEdge[1], cold.worstEdge[1]);
}

// A solve run in slices that reaches its iteration cap unconverged is a final answer like one
// call with that cap: the slice that ends the allowance names the same worst edge; an ordinary
// budget does not name one (a drag update is no answer).
TEST(DeformerTest, TheSliceThatEndsTheAllowanceNamesTheWorstEdge) {
  const Scene s = planarScene();
  const PolygonMesh mesh(s.mesh.positions, s.mesh.faces);
  const std::vector<Pin> pins = withTargets(s.pins, dragTargets(s, 1, 1));
  DeformOptions options;
  options.mode = DeformMode::MetricConformal;
  ASSERT_GT(deform(mesh, pins, options).iterations, 12);
  options.maxIterations = 12;  // inside the exact stage
  const DeformResult capped = deform(mesh, pins, options);
  ASSERT_FALSE(capped.converged);
  ASSERT_GE(capped.worstEdge[0], 0);
  Deformer deformer(mesh, pins, options);
  SolveBudget slice;
  slice.maxIterations = 4;
  int total = 0;
  DeformResult r;
  for (int call = 0; call < 3; ++call) {
    slice.endsAllowance = call == 2;
    r = deformer.solve(slice);
    total += r.iterations;
    EXPECT_FALSE(r.converged);
    if (call < 2) EXPECT_LT(r.worstEdge[0], 0) << "slice " << call;
  }
  EXPECT_EQ(total, capped.iterations);
  EXPECT_LT(maxDistance(r.positions, capped.positions), 1e-12 * sizeOf(capped.positions));
  EXPECT_EQ(r.worstEdge[0], capped.worstEdge[0]);
  EXPECT_EQ(r.worstEdge[1], capped.worstEdge[1]);
  EXPECT_EQ(r.worstError, capped.worstError);
}

// Both systems start polygon solves with an unconstrained ED AMAP: budgets that end inside it must
// not change where the solve ends (the next calls go on with it, from its own iterate: CV's
// corners would give a vertex's reciprocal back only to round-off where 3, 5 or more meet, as
// here, where the first ring of quads is split into triangles).
TEST(DeformerTest, BudgetedPolygonSolvesEndWhereAColdSolveEnds) {
  const GeneratedMesh band = circularQuadBand(5, 12);
  PolygonList faces;
  for (Index f = 0; f < band.faces.size(); ++f) {
    Index corner[4];
    for (int c = 0; c < 4; ++c) corner[c] = band.faces.vertex(f, c);
    if (f < 12) {
      faces.add({corner[0], corner[1], corner[2]});
      faces.add({corner[0], corner[2], corner[3]});
    } else {
      faces.add({corner[0], corner[1], corner[2], corner[3]});
    }
  }
  const PolygonMesh mesh(band.positions, faces);
  const Index V = mesh.numVertices();
  std::vector<Pin> pins;
  for (Index v : {Index(0), V / 3, V - 1}) pins.push_back({v, band.positions.row(v).transpose()});
  pins.back().target += Vector3(0.2, -0.1, 0.15);
  for (SpaceSystem system : {SpaceSystem::EdgeDeviation, SpaceSystem::CornerVariables}) {
    SCOPED_TRACE(system == SpaceSystem::EdgeDeviation ? "ed" : "cv");
    DeformOptions options;
    options.system = system;
    Deformer deformer(mesh, pins, options);
    SolveBudget one;
    one.maxIterations = 1;
    DeformResult r = deformer.solve(one);
    EXPECT_FALSE(r.converged);
    EXPECT_TRUE(r.budgetExhausted);
    EXPECT_TRUE(r.positions.allFinite());
    EXPECT_GT(r.maxConstraintError, 0.0);
    for (int call = 0; call < 5; ++call) {
      r = deformer.solve(one);
      EXPECT_FALSE(r.converged);
      EXPECT_TRUE(r.positions.allFinite());
    }
    r = deformer.solve();
    ASSERT_TRUE(r.converged);
    const DeformResult cold = deform(mesh, pins, options);
    ASSERT_TRUE(cold.converged);
    EXPECT_LT(maxDistance(r.positions, cold.positions), 1e-8 * sizeOf(cold.positions));
    // Budgets of one iteration all the way: the cold solve's iterations and result.
    Deformer stepwise(mesh, pins, options);
    const auto [stepped, total] = solveInSlices(stepwise, one, 2 * options.maxIterations);
    ASSERT_TRUE(stepped.converged);
    EXPECT_EQ(total, cold.iterations);
    EXPECT_EQ(maxDistance(stepped.positions, cold.positions), 0.0);
  }
}

// A small sphere pulled at four vertices: both systems' MC end phases climb above the
// constraint error they began at before they converge.
std::vector<Pin> climbingPull(const PolygonMesh& mesh) {
  const double offsets[4][3] = {{0.0079102904640018235, -0.39932183933392218, -0.3133897999392582},
                                {-0.48172845899923411, 0.3139446338798757, 0.24651164674500636},
                                {-0.12099737902532226, 0.33452153764731563, -0.18960187611408252},
                                {0.47334892242036775, 0.36925783917510202, 0.56347102378932501}};
  std::vector<Pin> pins;
  for (int p = 0; p < 4; ++p) {
    const Index v = p * mesh.numVertices() / 4 + 1;
    const Vector3 offset(offsets[p][0], offsets[p][1], offsets[p][2]);
    pins.push_back({v, mesh.positions().row(v).transpose() + 0.45 * offset});
  }
  return pins;
}

// Budgets that end where the end phase is farther from the constraints than where it began give
// back that start; the next call goes on with the phase's own iterate, to the cold solve's
// iterations and result bit for bit.
TEST(DeformerTest, BudgetsInsideAClimbingEndPhaseEndWhereAColdSolveEnds) {
  const GeneratedMesh sphere = uvSphere(6, 10);
  const PolygonMesh mesh(sphere.positions, sphere.faces);
  const std::vector<Pin> pins = climbingPull(mesh);
  for (SpaceSystem system : {SpaceSystem::EdgeDeviation, SpaceSystem::CornerVariables}) {
    SCOPED_TRACE(system == SpaceSystem::EdgeDeviation ? "ed" : "cv");
    DeformOptions options;
    options.mode = DeformMode::MetricConformal;
    options.system = system;
    const DeformResult cold = deform(mesh, pins, options);
    ASSERT_TRUE(cold.converged);
    ASSERT_TRUE(cold.history.back().kkt);
    // (budget, the iteration where its phase began) for each climbing step.
    std::vector<std::pair<int, int>> climbs;
    int start = 0;
    double startError = 0.0;
    for (const IterationReport& it : cold.history) {
      if (!it.kkt) {
        start = it.iteration;
        startError = it.constraintLInf;
      } else if (!it.kktAbandoned && it.constraintLInf > startError) {
        climbs.emplace_back(it.iteration, start);
      }
    }
    ASSERT_FALSE(climbs.empty());
    for (const auto& [budget, phaseStart] : climbs) {
      SCOPED_TRACE(budget);
      SolveBudget first;
      first.maxIterations = phaseStart;
      const DeformResult atStart = Deformer(mesh, pins, options).solve(first);
      Deformer deformer(mesh, pins, options);
      first.maxIterations = budget;
      const DeformResult stopped = deformer.solve(first);
      ASSERT_FALSE(stopped.converged);
      EXPECT_EQ(stopped.positions, atStart.positions);
      const DeformResult resumed = deformer.solve();
      ASSERT_TRUE(resumed.converged);
      EXPECT_EQ(stopped.iterations + resumed.iterations, cold.iterations);
      EXPECT_EQ(resumed.positions, cold.positions);
    }
  }
}

// A preview after a budget that stopped inside CV's end phase (SolveBudget::exactStage false)
// takes path steps from where the phase began, not SQP steps; the next full solve converges.
TEST(DeformerTest, APreviewAfterAStopInsideTheEndPhaseTakesNoSqpSteps) {
  const GeneratedMesh sphere = uvSphere(6, 10);
  const PolygonMesh mesh(sphere.positions, sphere.faces);
  const std::vector<Pin> pins = climbingPull(mesh);
  DeformOptions options;
  options.mode = DeformMode::MetricConformal;
  options.system = SpaceSystem::CornerVariables;
  const DeformResult cold = deform(mesh, pins, options);
  ASSERT_TRUE(cold.converged);
  const auto firstSqp = std::find_if(cold.history.begin(), cold.history.end(),
                                     [](const IterationReport& it) { return it.kkt; });
  ASSERT_NE(firstSqp, cold.history.end());
  // Later stops too: a phase begun again after the preview must not inherit the first one's
  // steps (their shortest step made it give up as wandering, 5.6e-2 of the size from cold).
  for (int into : {1, 4, 8}) {
    for (bool chord : {false, true}) {
      SCOPED_TRACE(std::to_string(into) + (chord ? " chord steps" : " full steps"));
      Deformer deformer(mesh, pins, options);
      SolveBudget budget;
      budget.maxIterations = firstSqp->iteration + into;
      ASSERT_TRUE(deformer.solve(budget).history.back().kkt);
      SolveBudget preview;
      preview.exactStage = false;
      preview.chordSteps = chord;
      preview.maxIterations = 3;
      const DeformResult previewed = deformer.solve(preview);
      EXPECT_TRUE(std::none_of(previewed.history.begin(), previewed.history.end(),
                               [](const IterationReport& it) { return it.kkt; }));
      const DeformResult released = deformer.solve();
      ASSERT_TRUE(released.converged);
      EXPECT_LE(released.maxConstraintError, options.tolerance);
      EXPECT_LT(maxDistance(released.positions, cold.positions), 1e-8 * sizeOf(cold.positions));
    }
  }
}

TEST(DeformerTest, ChordStepsFollowTheDragAndReleaseExactly) {
  for (bool planar : {true, false}) {
    const Scene s = planar ? planarScene() : spaceScene();
    const PolygonMesh mesh(s.mesh.positions, s.mesh.faces);
    Deformer deformer(mesh, s.pins);
    SolveBudget drag;
    drag.maxIterations = 2;
    drag.chordSteps = true;
    const int steps = 20;
    double worstPin = 0.0;
    int fromEarlierSolves = 0;
    for (int step = 1; step <= steps; ++step) {
      const DeformResult preview = deformer.solve(dragTargets(s, step, steps), drag);
      EXPECT_TRUE(preview.positions.allFinite());
      worstPin = std::max(worstPin, preview.maxPinError);
      for (const IterationReport& it : preview.history) fromEarlierSolves += it.fromEarlierSolves;
    }
    EXPECT_LT(worstPin, 1e-12);  // hard pins are exact in every preview
    // A drag along a line: most chord steps are combinations of earlier solves.
    EXPECT_GE(fromEarlierSolves, steps / 2);
    const std::vector<Vector3> last = dragTargets(s, steps, steps);
    const DeformResult released = deformer.solve(last);
    ASSERT_TRUE(released.converged);
    const DeformResult cold = deform(mesh, withTargets(s.pins, last));
    EXPECT_LT(maxDistance(released.positions, cold.positions), 1e-8 * sizeOf(cold.positions));
  }
}

// SolveBudget::releaseFirstStage frees the AMAP stage's factorisation before the exact stage:
// that call's result is the one a deformer that keeps it gives, bit for bit; later calls
// analyse and factorise the AMAP stage afresh (where the kept one would serve chord steps) and
// end where a cold solve ends.
TEST(DeformerTest, AReleasedFirstStageChangesNothingAndFactorisesAfreshLater) {
  for (bool planar : {true, false}) {
    const Scene s = planar ? planarScene() : spaceScene();
    const PolygonMesh mesh(s.mesh.positions, s.mesh.faces);
    DeformOptions options;
    options.mode = DeformMode::MetricConformal;
    Deformer kept(mesh, s.pins, options), released(mesh, s.pins, options);
    SolveBudget release;
    release.releaseFirstStage = true;
    const std::vector<Vector3> first = dragTargets(s, 1, 3);
    const DeformResult a = kept.solve(first);
    const DeformResult b = released.solve(first, release);
    ASSERT_TRUE(a.converged) << planar;
    EXPECT_EQ(a.iterations, b.iterations) << planar;
    EXPECT_EQ(maxDistance(a.positions, b.positions), 0.0) << planar;
    // A drag's previews after the release, then the next exact release.
    SolveBudget preview;
    preview.maxIterations = 2;
    preview.exactStage = false;
    preview.chordSteps = true;
    for (int step = 2; step <= 3; ++step) {
      const DeformResult p = released.solve(dragTargets(s, step, 3), preview);
      EXPECT_TRUE(p.positions.allFinite()) << planar << " preview " << step;
      EXPECT_LT(p.maxPinError, 1e-12) << planar << " preview " << step;
    }
    const std::vector<Vector3> last = dragTargets(s, 3, 3);
    const DeformResult again = released.solve(last, release);
    ASSERT_TRUE(again.converged) << planar;
    const DeformResult cold = deform(mesh, withTargets(s.pins, last), options);
    ASSERT_TRUE(cold.converged) << planar;
    EXPECT_LT(maxDistance(again.positions, cold.positions), 1e-8 * sizeOf(cold.positions))
        << planar;
    // In slices (Drag Pins' confirm): freed only once the exact stage starts, so the AMAP
    // stage's chord steps go on from slice to slice and the end is deform()'s, bit for bit.
    for (int slice : {1, 3}) {
      Deformer sliced(mesh, withTargets(s.pins, last), options);
      SolveBudget part = release;
      part.maxIterations = slice;
      const auto [r, total] = solveInSlices(sliced, part, options.maxIterations);
      ASSERT_TRUE(r.converged) << planar << " slices of " << slice;
      EXPECT_EQ(total, cold.iterations) << planar << " slices of " << slice;
      EXPECT_EQ(maxDistance(r.positions, cold.positions), 0.0) << planar << " slices of " << slice;
    }
  }
}

// One chord iteration per update: a preview that restarted every update at alpha0 would stay
// about one alpha0-weighted step from the constraints (percents of the size here); keeping
// the weight (GaussNewtonOptions::trackingAlphaFloor, on for these cheap factorisations)
// settles each update on the constraints, near the shape a full solve gives.
TEST(DeformerTest, ChordPreviewsOfPolygonMeshesSettleOnTheirConstraints) {
  for (bool planar : {true, false}) {
    Scene s = planar ? Scene{quadGrid(12, 12), {}, Vector3(0.3, 0.15, 0.0)}
                     : Scene{circularQuadBand(8, 16), {}, Vector3(0.2, 0.1, 0.3)};
    const Index V = s.mesh.positions.rows();
    for (Index v : {Index(0), V / 2 + 3, V - 1})
      s.pins.push_back({v, s.mesh.positions.row(v).transpose()});
    const PolygonMesh mesh(s.mesh.positions, s.mesh.faces);
    Deformer deformer(mesh, s.pins);
    ASSERT_TRUE(deformer.solve().converged);
    SolveBudget drag;
    drag.maxIterations = 1;
    drag.chordSteps = true;
    drag.exactStage = false;
    const int steps = 30;
    DeformResult preview;
    for (int step = 1; step <= steps; ++step) {
      preview = deformer.solve(dragTargets(s, step, steps), drag);
    }
    const std::vector<Vector3> last = dragTargets(s, steps, steps);
    const DeformResult cold = deform(mesh, withTargets(s.pins, last));
    ASSERT_TRUE(cold.converged);
    const double size = sizeOf(cold.positions);
    EXPECT_LT(maxDistance(preview.positions, cold.positions), 1e-3 * size) << planar;
    EXPECT_LT(preview.maxConstraintError, 1e-2) << planar;
    const DeformResult released = deformer.solve(last);
    ASSERT_TRUE(released.converged);
    EXPECT_LT(maxDistance(released.positions, cold.positions), 1e-8 * size) << planar;
  }
}

Scene bandScene(Index rings, Index segments) {
  Scene s{circularQuadBand(rings, segments), {}, Vector3(0.2, 0.1, 0.3)};
  const Index V = s.mesh.positions.rows();
  for (Index v : {Index(0), Index(3), V / 2 + 3, V - 1})
    s.pins.push_back({v, s.mesh.positions.row(v).transpose()});
  return s;
}

// A relaxed preview solves ED AMAP over the edges and face diagonals: a Möbius image of the rest
// shape has zero energy there too (every vertex pair moves by the one map), so pins at such an
// image give that map on every vertex (alpha_inv = 0, as the notes' oracle).
TEST(DeformerTest, RelaxedPreviewsReproduceAMoebiusMap) {
  Scene s = bandScene(8, 16);
  const PolygonMesh mesh(s.mesh.positions, s.mesh.faces);
  // Scaled first (still a Möbius map): the band spans 6 units, through the inversion spheres.
  const Positions image = testing::mapped(
      s.mesh.positions, [](const Vector3& p) { return testing::spaceMoebius(0.3 * p); });
  DeformOptions options;
  options.alphaInversion = 0.0;
  Deformer deformer(mesh, s.pins, options);
  std::vector<Vector3> targets;
  for (const Pin& pin : s.pins) targets.push_back(image.row(pin.vertex).transpose());
  SolveBudget preview;
  preview.chordSteps = true;
  preview.preview = PreviewProblem::Relaxed;
  const DeformResult r = deformer.solve(targets, preview);
  EXPECT_TRUE(r.relaxedPreview);
  ASSERT_TRUE(r.converged);
  EXPECT_LT(maxDistance(r.positions, image), 1e-7 * sizeOf(image));
  // The release solves CV from the cold start, and reproduces the map too.
  const DeformResult released = deformer.solve();
  EXPECT_FALSE(released.relaxedPreview);
  ASSERT_TRUE(released.converged);
  EXPECT_LT(maxDistance(released.positions, image), 1e-7 * sizeOf(image));
}

// Previews that solve the relaxed problem keep the pins exact, and the release (a solve without
// chord steps) solves the mode's problem from their shape, to where a cold solve ends.
TEST(DeformerTest, RelaxedPreviewsReleaseToTheColdSolve) {
  const std::pair<SpaceSystem, DeformMode> cases[] = {
      {SpaceSystem::CornerVariables, DeformMode::Amap},
      {SpaceSystem::CornerVariables, DeformMode::MetricConformal},
      {SpaceSystem::EdgeDeviation, DeformMode::Amap}};
  for (const auto& [system, mode] : cases) {
    const Scene s = bandScene(8, 16);
    const PolygonMesh mesh(s.mesh.positions, s.mesh.faces);
    DeformOptions options;
    options.mode = mode;
    options.system = system;
    Deformer deformer(mesh, s.pins, options);
    ASSERT_TRUE(deformer.solve().converged);
    SolveBudget drag;
    drag.maxIterations = 1;
    drag.chordSteps = true;
    drag.exactStage = false;
    drag.preview = PreviewProblem::Relaxed;
    const int steps = 20;
    for (int step = 1; step <= steps; ++step) {
      const DeformResult p = deformer.solve(dragTargets(s, step, steps), drag);
      EXPECT_TRUE(p.relaxedPreview) << step;
      EXPECT_TRUE(p.positions.allFinite()) << step;
      EXPECT_LT(p.maxPinError, 1e-12) << step;
      EXPECT_EQ(p.maxConstraintError, 0.0) << step;  // the relaxed problem has no constraints
    }
    const std::vector<Vector3> last = dragTargets(s, steps, steps);
    const DeformResult cold = deform(mesh, withTargets(s.pins, last), options);
    ASSERT_TRUE(cold.converged);
    // Released in slices, as Drag Pins solves ahead and then confirms: the first slice takes
    // the preview over (keeping it for moves that could follow), the confirm's free it.
    SolveBudget slice;
    slice.maxIterations = 2;
    const DeformResult ahead = deformer.solve(slice);
    ASSERT_TRUE(ahead.budgetExhausted);
    slice.releaseFirstStage = true;
    auto [released, total] = solveInSlices(deformer, slice, options.maxIterations);
    total += ahead.iterations;
    ASSERT_TRUE(released.converged)
        << spaceSystemName(system) << " " << static_cast<int>(mode) << " after " << total;
    EXPECT_FALSE(released.relaxedPreview);
    // It starts where the cold solve starts and takes its path: the same shape, bit for bit.
    EXPECT_EQ(maxDistance(released.positions, cold.positions), 0.0)
        << spaceSystemName(system) << " " << static_cast<int>(mode);
    EXPECT_EQ(total, cold.iterations) << spaceSystemName(system) << " " << static_cast<int>(mode);
    // Previews after the release start afresh from its shape; the next release again ends at
    // the cold solve.
    const DeformResult back = deformer.solve(dragTargets(s, steps / 2, steps), drag);
    EXPECT_TRUE(back.relaxedPreview);
    EXPECT_LT(back.maxPinError, 1e-12);
    const std::vector<Vector3> middle = dragTargets(s, steps / 2, steps);
    const DeformResult again = deformer.solve(middle);
    const DeformResult coldMiddle = deform(mesh, withTargets(s.pins, middle), options);
    ASSERT_TRUE(again.converged && coldMiddle.converged);
    EXPECT_EQ(maxDistance(again.positions, coldMiddle.positions), 0.0)
        << spaceSystemName(system) << " " << static_cast<int>(mode);
  }
}

// Vertices outside a region solve stay exactly at rest in relaxed previews too.
TEST(DeformerTest, RelaxedPreviewsKeepTheRegion) {
  const Scene s = bandScene(8, 16);
  const PolygonMesh mesh(s.mesh.positions, s.mesh.faces);
  DeformOptions options;
  options.regionRings = 2;
  Deformer deformer(mesh, s.pins, options);
  SolveBudget drag;
  drag.maxIterations = 1;
  drag.chordSteps = true;
  drag.preview = PreviewProblem::Relaxed;
  DeformResult p;
  for (int step = 1; step <= 5; ++step) p = deformer.solve(dragTargets(s, step, 5), drag);
  ASSERT_TRUE(p.relaxedPreview);
  const DeformResult whole = deform(mesh, withTargets(s.pins, dragTargets(s, 5, 5)), options);
  Index outside = 0;
  for (Index v = 0; v < mesh.numVertices(); ++v) {
    // The region is what the cold region solve moved; every other vertex is bit-for-bit rest.
    if ((whole.positions.row(v) - s.mesh.positions.row(v)).norm() == 0.0) {
      ++outside;
      EXPECT_EQ((p.positions.row(v) - s.mesh.positions.row(v)).norm(), 0.0) << v;
    }
  }
  EXPECT_GT(outside, mesh.numVertices() / 4);
}

// Auto previews relaxed from kRelaxedPreviewPolygons polygons; Relaxed means nothing to planar
// and triangle meshes, whose previews are cheap already.
TEST(DeformerTest, AutoPreviewsRelaxedOnLargePolygonMeshesOnly) {
  SolveBudget drag;
  drag.maxIterations = 1;
  drag.chordSteps = true;
  {
    const Scene large = bandScene(kRelaxedPreviewPolygons / 80 + 1, 80);
    const PolygonMesh mesh(large.mesh.positions, large.mesh.faces);
    ASSERT_EQ(mesh.numFaces(), kRelaxedPreviewPolygons);
    Deformer deformer(mesh, large.pins);
    EXPECT_TRUE(deformer.relaxesPreviews());
    EXPECT_TRUE(deformer.solve(dragTargets(large, 1, 10), drag).relaxedPreview);
    SolveBudget full = drag;
    full.preview = PreviewProblem::Full;
    EXPECT_FALSE(deformer.relaxesPreviews(PreviewProblem::Full));
    EXPECT_FALSE(deformer.solve(dragTargets(large, 2, 10), full).relaxedPreview);
    // A region solve counts the faces that move: three rings of the pins are a small mesh.
    DeformOptions region;
    region.regionRings = 3;
    Deformer local(mesh, large.pins, region);
    EXPECT_FALSE(local.relaxesPreviews());
    EXPECT_FALSE(local.solve(dragTargets(large, 1, 10), drag).relaxedPreview);
    EXPECT_TRUE(local.relaxesPreviews(PreviewProblem::Relaxed));
  }
  const Scene small = bandScene(8, 16);
  Scene planar{quadGrid(8, 8), {}, Vector3(0.1, 0.2, 0.0)};
  for (Index v : {Index(0), Index(40), Index(80)})
    planar.pins.push_back({v, planar.mesh.positions.row(v).transpose()});
  const Scene* const cases[] = {&small, &planar, nullptr};  // nullptr: a triangle mesh
  for (const Scene* s : cases) {
    const Scene triangles = spaceScene();
    const Scene& scene = s ? *s : triangles;
    const PolygonMesh mesh(scene.mesh.positions, scene.mesh.faces);
    Deformer deformer(mesh, scene.pins);
    EXPECT_FALSE(deformer.relaxesPreviews());
    EXPECT_FALSE(deformer.solve(dragTargets(scene, 1, 10), drag).relaxedPreview);
    SolveBudget relaxed = drag;
    relaxed.preview = PreviewProblem::Relaxed;
    EXPECT_EQ(deformer.relaxesPreviews(PreviewProblem::Relaxed), s == &small);
    EXPECT_EQ(deformer.solve(dragTargets(scene, 2, 10), relaxed).relaxedPreview, s == &small);
  }
}

TEST(DeformerTest, WrongTargetsGetTheirErrors) {
  const Scene s = planarScene();
  const PolygonMesh mesh(s.mesh.positions, s.mesh.faces);
  Deformer deformer(mesh, s.pins);
  EXPECT_THROW(deformer.solve(std::vector<Vector3>(2, Vector3::Zero())), InvalidPinsError);
  std::vector<Vector3> off = dragTargets(s, 1, 1);
  off[0].z() = 0.5;  // off the plane of a planar Deformer
  EXPECT_THROW(deformer.solve(off), InvalidPinsError);
  off[0] = Vector3(std::nan(""), 0.0, 0.0);
  EXPECT_THROW(deformer.solve(off), InvalidPinsError);
  // A failed call leaves the Deformer usable.
  EXPECT_TRUE(deformer.solve(dragTargets(s, 1, 1)).converged);
}

}  // namespace
}  // namespace moebius
