// The brush environment (our reconstruction of the paper's 4.3 task):
// geometry of stroke shapes, the six features on hand-made cases, blocking,
// the backward signal, the reward, episodes, shape files and validation.
#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <cmath>
#include <numbers>
#include <set>
#include <string>
#include <vector>

#include "common/brush/shape.h"
#include "common/environment.h"
#include "common/environments/brush.h"
#include "common/policy.h"
#include "common/random.h"

namespace rpgpe {
namespace {

using brush::Point;
using brush::StrokeShape;
using ::testing::HasSubstr;
constexpr double kPi = std::numbers::pi;

// A straight horizontal stroke from (0, 0) to (length, 0), half-width w.
StrokeShape Straight(double length = 60, double w = 3) {
  return *StrokeShape::Create("straight", {{0, 0}, {length, 0}}, {w, w});
}

// A circular arc of radius R turning left (counter-clockwise) from (0, 0)
// heading +x; `sign` -1 turns right.
StrokeShape Arc(double radius, double sign, double w = 3) {
  std::vector<Point> points;
  std::vector<double> widths;
  for (int k = 0; k <= 60; ++k) {
    const double a = k * (kPi / 2) / 60;  // a quarter circle
    points.push_back({radius * std::sin(a), sign * radius * (1 - std::cos(a))});
    widths.push_back(w);
  }
  return *StrokeShape::Create("arc", points, widths);
}

TEST(StrokeShape, ResamplesToUnitSpacing) {
  const StrokeShape s = Straight(10.5);
  EXPECT_DOUBLE_EQ(s.length(), 10.5);
  ASSERT_EQ(s.size(), 12);  // 0, 1, ..., 10, 10.5
  EXPECT_DOUBLE_EQ(s.axis()[3].x, 3.0);
  EXPECT_DOUBLE_EQ(s.axis().back().x, 10.5);
}

TEST(StrokeShape, NearestAxisPointAndSignedOffset) {
  const StrokeShape s = Straight();
  const StrokeShape::Nearest above = s.NearestAxisPoint({20.3, 1.5});
  EXPECT_NEAR(above.s, 20.3, 1e-12);
  EXPECT_NEAR(above.offset, 1.5, 1e-12);  // left of the +x tangent
  const StrokeShape::Nearest below = s.NearestAxisPoint({7.0, -2.0});
  EXPECT_NEAR(below.s, 7.0, 1e-12);
  EXPECT_NEAR(below.offset, -2.0, 1e-12);
  // A window restricts the search: the nearest point within [30, 40].
  EXPECT_NEAR(s.NearestAxisPoint({20.0, 0.0}, 30, 40).s, 30.0, 1e-12);
}

TEST(StrokeShape, CurvatureSignAndMagnitudeOnArcs) {
  // Curvature of a circle of radius R is 1/R; the sampled polyline's is
  // within O(1/R^2) of it (chord angle differences at unit spacing).
  const StrokeShape left = Arc(20, +1);
  const StrokeShape right = Arc(20, -1);
  EXPECT_NEAR(left.CurvatureAt(10), 1.0 / 20, 1e-3);
  EXPECT_NEAR(right.CurvatureAt(10), -1.0 / 20, 1e-3);
  EXPECT_EQ(Straight().CurvatureAt(10), 0.0);
}

TEST(StrokeShape, SignedDistanceInsideOutsideAndAtTheCaps) {
  const StrokeShape s = Straight(60, 3);
  EXPECT_NEAR(s.SignedDistance({30, 0}), 3.0, 1e-12);    // on the axis
  EXPECT_NEAR(s.SignedDistance({30, 2}), 1.0, 1e-12);    // inside
  EXPECT_NEAR(s.SignedDistance({30, -5}), -2.0, 1e-12);  // outside
  EXPECT_NEAR(s.SignedDistance({-3, 0}), 0.0, 1e-12);    // on the round start cap
  EXPECT_NEAR(s.SignedDistance({63, 4}), 3 - 5, 1e-12);  // beyond the end cap: 3 - |(3, 4)|
}

TEST(StrokeShape, OutlineLiesOnTheBoundary) {
  const StrokeShape s = Arc(25, -1, 2.5);
  for (const Point& p : s.Outline()) EXPECT_NEAR(s.SignedDistance(p), 0.0, 0.05);
}

TEST(StrokeShape, RejectsBadCentrelinesNamingTheShape) {
  EXPECT_THAT(StrokeShape::Create("x", {{0, 0}}, {1}).status().message(), HasSubstr("shape x"));
  EXPECT_THAT(StrokeShape::Create("y", {{0, 0}, {5, 0}}, {1, 0}).status().message(),
              HasSubstr("half-width 1"));
  EXPECT_THAT(StrokeShape::Create("z", {{0, 0}, {NAN, 0}}, {1, 1}).status().message(),
              HasSubstr("not finite"));
}

TEST(ShapeLibrary, TrainingAndTestSetsAreValidAndDistinct) {
  EXPECT_GE(brush::TrainingShapes().size(), 10u);
  EXPECT_GE(brush::TestShapes().size(), 4u);
  std::set<std::string> names;
  for (const StrokeShape& s : brush::TrainingShapes()) names.insert(s.name());
  for (const StrokeShape& s : brush::TestShapes()) {
    EXPECT_THAT(s.name(), HasSubstr("oblique"));
    names.insert(s.name());
    // Oblique: the start tangent is 30 to 60 degrees off the axes.
    const double deg = std::abs(s.TangentAt(0)) * 180 / kPi;
    EXPECT_GE(deg, 29.9);
    EXPECT_LE(deg, 60.1);
  }
  EXPECT_EQ(names.size(), brush::TrainingShapes().size() + brush::TestShapes().size());
}

TEST(ShapeFile, ParsesAndRejectsNamingTheLine) {
  const auto shapes = brush::ParseShapes(
      "# two strokes\nshape a\n0 0 2\n10 0 2\nend\n\nshape b\n0 0 1\n0 10 1.5 # up\nend\n");
  ASSERT_TRUE(shapes.ok()) << shapes.status();
  ASSERT_EQ(shapes->size(), 2u);
  EXPECT_EQ((*shapes)[1].name(), "b");
  EXPECT_NEAR((*shapes)[1].HalfWidthAt(10), 1.5, 1e-12);
  EXPECT_THAT(brush::ParseShapes("shape a\n0 0\nend\n").status().message(), HasSubstr("line 2"));
  EXPECT_THAT(brush::ParseShapes("0 0 1\n").status().message(), HasSubstr("line 1"));
  EXPECT_THAT(brush::ParseShapes("shape a\n0 0 1\n5 0 1\n").status().message(),
              HasSubstr("no 'end'"));
  EXPECT_FALSE(brush::ParseShapes("").ok());
  EXPECT_EQ(brush::LoadShapes("/nonexistent/shapes.txt").status().code(),
            absl::StatusCode::kNotFound);
}

// A brush centred on the axis at the start of a straight stroke, heading
// along it: start_offset and start_heading 0 remove the perturbation, and
// unit action scales make the actions the geometric quantities.
BrushParams Centred() {
  BrushParams p;
  p.start_offset = 0;
  p.start_heading = 0;
  p.turn_scale = p.radius_scale = p.rotation_scale = 1;
  return p;
}

TEST(BrushEnvironment, ActionsAreScaledThenClipped) {
  const StrokeShape shape = Straight(60, 3);
  BrushParams params = Centred();
  params.turn_scale = 0.2;
  BrushEnvironment env(params);
  RandomStream rng(1, 0, 0, StreamId::kRollout);
  Eigen::VectorXd state(6);
  env.ResetOnShape(shape, rng, &state);
  env.Step(Eigen::Vector3d(1.0, 0, 0), rng, &state);  // turn 0.2 rad
  EXPECT_NEAR(state[0], 0.2 / kPi, 1e-12);
  env.ResetOnShape(shape, rng, &state);
  env.Step(Eigen::Vector3d(100.0, 0, 0), rng, &state);  // 20 rad, clipped to max_turn = 1
  EXPECT_TRUE(env.last_step_blocked());                 // 1 rad off the axis leaves the shape
}

TEST(BrushEnvironment, CentredMoveAlongAStraightStrokeGivesZeroFeatures) {
  const StrokeShape shape = Straight(60, 3);
  BrushEnvironment env(Centred());
  RandomStream rng(1, 0, 0, StreamId::kRollout);
  Eigen::VectorXd state(6);
  env.ResetOnShape(shape, rng, &state);
  EXPECT_EQ(state, Eigen::VectorXd::Zero(6));
  const double r0 = env.footprints()[0].radius;
  EXPECT_DOUBLE_EQ(r0, 0.6 * 3);

  const StepOutcome out = env.Step(Eigen::Vector3d::Zero(), rng, &state);
  EXPECT_EQ(state, Eigen::VectorXd::Zero(6));
  EXPECT_FALSE(env.last_step_blocked());
  // The move is one radius along the axis.
  EXPECT_NEAR(env.footprints()[1].centre.x, r0, 1e-12);
  EXPECT_NEAR(env.footprints()[1].centre.y, 0.0, 1e-12);
  // Reward (1 + 0 + 0) / (0 + 0 + epsilon).
  EXPECT_NEAR(out.reward, 1.0 / 0.05, 1e-9);
  EXPECT_FALSE(out.done);
}

TEST(BrushEnvironment, FeaturesOfAnOffsetTurnedMove) {
  const StrokeShape shape = Straight(60, 3);
  BrushEnvironment env(Centred());
  RandomStream rng(1, 0, 0, StreamId::kRollout);
  Eigen::VectorXd state(6);
  env.ResetOnShape(shape, rng, &state);
  const double r = env.footprints()[0].radius;  // 1.8: room for an offset of 1.2
  // Turn left by 0.3 rad and rotate the heading by 0.2: the centre moves to
  // (r cos 0.3, r sin 0.3).
  env.Step(Eigen::Vector3d(0.3, 0.0, 0.2), rng, &state);
  EXPECT_NEAR(state[0], 0.3 / kPi, 1e-12);                    // omega / pi
  EXPECT_NEAR(state[1], 0.2 / kPi, 1e-12);                    // phi / pi
  EXPECT_NEAR(state[2], (r * std::sin(0.3) / r) / 2, 1e-12);  // d / 2, left positive
  EXPECT_EQ(state[3], 0.0);                                   // straight: no curvature
  EXPECT_EQ(state[5], 0.0);                                   // forward
}

TEST(BrushEnvironment, CurvatureFeaturesFollowTheBendAndItsSign) {
  for (double sign : {1.0, -1.0}) {
    const StrokeShape shape = Arc(20, sign);
    BrushEnvironment env(Centred());
    RandomStream rng(1, 0, 0, StreamId::kRollout);
    Eigen::VectorXd state(6);
    env.ResetOnShape(shape, rng, &state);
    const double r = env.footprints()[0].radius;
    EXPECT_NEAR(state[3], sign * r / 20, 2e-3) << sign;  // kappa1 = r / R
    EXPECT_NEAR(state[4], sign * r / 20, 2e-3) << sign;
  }
}

TEST(BrushEnvironment, AMoveLeavingTheShapeIsBlockedEarnsZeroAndStays) {
  const StrokeShape shape = Straight(60, 3);
  BrushEnvironment env(Centred());
  RandomStream rng(1, 0, 0, StreamId::kRollout);
  Eigen::VectorXd state(6);
  env.ResetOnShape(shape, rng, &state);
  // Straight up (turn pi/2 is within max_turn = 1 only when clipped: use
  // max_turn's bound, 1 rad, and a larger radius so the footprint pokes out).
  const StepOutcome out = env.Step(Eigen::Vector3d(1.0, 0.3, 0.0), rng, &state);
  EXPECT_TRUE(env.last_step_blocked());
  EXPECT_EQ(out.reward, 0.0);
  ASSERT_EQ(env.footprints().size(), 2u);
  EXPECT_EQ(env.footprints()[1].centre.x, env.footprints()[0].centre.x);
  EXPECT_EQ(env.footprints()[1].radius, env.footprints()[0].radius);
}

TEST(BrushEnvironment, DrawingBackwardSetsTheSignalAndEarnsZero) {
  const StrokeShape shape = Straight(60, 3);
  BrushParams params = Centred();
  params.max_turn = kPi;
  BrushEnvironment env(params);
  RandomStream rng(1, 0, 0, StreamId::kRollout);
  Eigen::VectorXd state(6);
  env.ResetOnShape(shape, rng, &state);
  for (int k = 0; k < 3; ++k) env.Step(Eigen::Vector3d::Zero(), rng, &state);
  EXPECT_EQ(state[5], 0.0);
  // Turn around: move back along the axis by one radius.
  const StepOutcome back = env.Step(Eigen::Vector3d(kPi, 0, 0), rng, &state);
  EXPECT_FALSE(env.last_step_blocked());
  EXPECT_EQ(state[5], 1.0);
  EXPECT_EQ(back.reward, 0.0);
}

TEST(BrushEnvironment, RewardPenalisesOffsetAndRoughMotion) {
  const StrokeShape shape = Straight(60, 3);
  BrushEnvironment env(Centred());
  RandomStream rng(1, 0, 0, StreamId::kRollout);
  Eigen::VectorXd state(6);
  env.ResetOnShape(shape, rng, &state);
  // Radius change only: r' = r e^0.2 with r = 0.6 w, d = omega = phi = 0;
  // E_posture = |delta r| / r = e^0.2 - 1, and the coverage term of
  // E_location |r' - 0.6 w| / w = 0.6 (e^0.2 - 1).
  const StepOutcome out = env.Step(Eigen::Vector3d(0, 0.2, 0), rng, &state);
  const double e = std::exp(0.2) - 1;
  EXPECT_NEAR(out.reward, 1.0 / (e + 0.6 * e + 0.05), 1e-9);
  // Without the coverage term, the note's reward.
  BrushParams plain = Centred();
  plain.coverage_weight = 0;
  BrushEnvironment env2(plain);
  env2.ResetOnShape(shape, rng, &state);
  EXPECT_NEAR(env2.Step(Eigen::Vector3d(0, 0.2, 0), rng, &state).reward, 1.0 / (e + 0.05), 1e-9);
}

TEST(BrushEnvironment, EpisodeEndsAtTheEndOfTheAxis) {
  const StrokeShape shape = Straight(20, 3);
  BrushEnvironment env(Centred());
  RandomStream rng(1, 0, 0, StreamId::kRollout);
  Eigen::VectorXd state(6);
  env.ResetOnShape(shape, rng, &state);
  int steps = 0;
  bool done = false;
  while (!done && steps < 100) done = env.Step(Eigen::Vector3d::Zero(), rng, &state).done, ++steps;
  EXPECT_TRUE(done);
  // Steps of 1.8 from 0: done once s >= 20 - 1.8, i.e. after 11 steps (19.8).
  EXPECT_EQ(steps, 11);
}

TEST(BrushEnvironment, TrainingAndTestEpisodesDrawFromTheirSets) {
  BrushEnvironment env{BrushParams{}};
  Eigen::VectorXd state(6);
  std::set<std::string> train, test;
  for (int i = 0; i < 200; ++i) {
    RandomStream a(7, 0, i, StreamId::kRollout);
    env.Reset(a, &state);
    train.insert(env.shape()->name());
    RandomStream b(7, 0, i, StreamId::kTestRollout);
    env.Reset(b, &state);
    test.insert(env.shape()->name());
  }
  EXPECT_EQ(train.size(), brush::TrainingShapes().size());  // all of them, none of the tests
  EXPECT_EQ(test.size(), brush::TestShapes().size());
  for (const std::string& n : test) EXPECT_THAT(n, HasSubstr("oblique"));
  for (const std::string& n : train) EXPECT_THAT(n, ::testing::Not(HasSubstr("oblique")));
}

TEST(BrushEnvironment, RegisteredWithTheDocumentedDefaults) {
  auto info = EnvironmentRegistry::Global().Info("brush");
  ASSERT_TRUE(info.ok());
  EXPECT_EQ(info->state_dim, 6);
  EXPECT_EQ(info->action_dim, 3);
  EXPECT_EQ(info->defaults.horizon, 30);
  EXPECT_EQ(info->defaults.discount, 0.99);
  auto policy = MakePolicy(PolicySpec{}, "brush");
  ASSERT_TRUE(policy.ok());
  EXPECT_EQ((*policy)->num_params(), 21);  // (6 features + bias) x 3 actions
}

TEST(BrushEnvironment, BadParametersNameTheField) {
  auto bad = EnvironmentRegistry::Global().Create({"brush", {{"r_min", -1}}});
  EXPECT_THAT(bad.status().message(), HasSubstr("env.params.r_min"));
  auto order = EnvironmentRegistry::Global().Create({"brush", {{"r_min", 3}, {"r_max", 2}}});
  EXPECT_THAT(order.status().message(), HasSubstr("env.params.r_max"));
  auto unknown = EnvironmentRegistry::Global().Create({"brush", {{"bristles", 3}}});
  EXPECT_FALSE(unknown.ok());
}

TEST(DrawStroke, ZeroPolicyPaintsACentredStrokeToTheEnd) {
  const StrokeShape shape = Straight(40, 3);
  auto policy = MakePolicy(PolicySpec{}, "brush");
  ASSERT_TRUE(policy.ok());
  double total = 0;
  auto footprints =
      DrawStroke(Centred(), shape, **policy, Eigen::VectorXd::Zero(21), 100, 1, &total);
  ASSERT_TRUE(footprints.ok()) << footprints.status();
  EXPECT_GE(footprints->back().centre.x, 40 - 1.8 - 1e-9);
  EXPECT_NEAR(total, 20.0 * (footprints->size() - 1), 1e-6);  // every step centred: 1 / 0.05
  EXPECT_FALSE(DrawStroke(Centred(), shape, **policy, Eigen::VectorXd::Zero(3), 10, 1).ok());
}

}  // namespace
}  // namespace rpgpe
