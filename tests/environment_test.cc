// Environment descriptors (common/environment.h): the parameter schema and
// its checks, the checks of a descriptor a worker announces, and
// fingerprints (common/environment_fingerprint.h): deterministic, equal for
// equal code, different when one bit of one return differs.
#include "common/environment.h"

#include <Eigen/Core>
#include <cmath>
#include <limits>
#include <memory>
#include <set>
#include <string>

#include "absl/status/status.h"
#include "common/environment_fingerprint.h"
#include "gmock/gmock.h"
#include "gtest/gtest.h"

namespace rpgpe {
namespace {

using ::testing::HasSubstr;
using ::testing::StartsWith;

// lq, wrapped: the same dynamics, and with `nudge` the reward of every step
// moved to the next double above it (a difference in the last bit, as
// another libm or a numpy port could make).
class WrappedLq : public Environment {
 public:
  WrappedLq(std::unique_ptr<Environment> lq, bool nudge) : lq_(std::move(lq)), nudge_(nudge) {}
  int state_dim() const override { return lq_->state_dim(); }
  int action_dim() const override { return lq_->action_dim(); }
  void Reset(RandomStream& rng, Eigen::VectorXd* state) override { lq_->Reset(rng, state); }
  StepOutcome Step(const Eigen::VectorXd& action, RandomStream& rng,
                   Eigen::VectorXd* state) override {
    StepOutcome out = lq_->Step(action, rng, state);
    if (nudge_) out.reward = std::nextafter(out.reward, INFINITY);
    return out;
  }

 private:
  std::unique_ptr<Environment> lq_;
  const bool nudge_;
};

void RegisterLqCopy(const std::string& name, bool nudge) {
  EnvironmentInfo info = *EnvironmentRegistry::Global().Info("lq");
  info.name = name;
  EnvironmentRegistry::Global().Register(
      info, [nudge](const EnvSpec& spec) -> absl::StatusOr<std::unique_ptr<Environment>> {
        absl::StatusOr<std::unique_ptr<Environment>> lq =
            EnvironmentRegistry::Global().Create({"lq", spec.params});
        if (!lq.ok()) return lq.status();
        return std::make_unique<WrappedLq>(*std::move(lq), nudge);
      });
}

TEST(Fingerprint, IsDeterministicAndDiffersBetweenTheBuiltInEnvironments) {
  std::set<std::string> seen;
  for (const char* name : {"brush", "lq", "mountain-car", "synthetic"}) {
    absl::StatusOr<std::string> a = EnvironmentFingerprint(name);
    absl::StatusOr<std::string> b = EnvironmentFingerprint(name);
    ASSERT_TRUE(a.ok()) << name << ": " << a.status();
    EXPECT_EQ(*a, *b) << name;
    EXPECT_THAT(*a, StartsWith("p1:"));
    EXPECT_EQ(a->size(), 3u + 16u);
    EXPECT_TRUE(seen.insert(*a).second) << name << " shares its fingerprint";
  }
}

TEST(Fingerprint, EqualCodeGetsTheSameFingerprintAndALastBitDifferenceAnother) {
  RegisterLqCopy("lq-copy", /*nudge=*/false);
  RegisterLqCopy("lq-last-bit", /*nudge=*/true);
  const std::string lq = *EnvironmentFingerprint("lq");
  // The name is not part of the fingerprint: what is computed is.
  EXPECT_EQ(*EnvironmentFingerprint("lq-copy"), lq);
  EXPECT_NE(*EnvironmentFingerprint("lq-last-bit"), lq);
}

TEST(Fingerprint, ProbeSetHasTwoPoliciesOfNineRollouts) {
  absl::StatusOr<std::vector<RolloutResult>> results = FingerprintProbeResults("mountain-car");
  ASSERT_TRUE(results.ok()) << results.status();
  ASSERT_EQ(results->size(), 2u * kFingerprintSamplesPerPolicy);
  // The probe thetas are not degenerate: the returns are not all equal.
  std::set<double> returns;
  for (const RolloutResult& r : *results) returns.insert(r.ret);
  EXPECT_GT(returns.size(), 1u);
  EXPECT_EQ(FingerprintOf(*results), *EnvironmentFingerprint("mountain-car"));
  // FNV-1a 64 of nothing is its offset basis.
  EXPECT_EQ(FingerprintOf({}), "p1:cbf29ce484222325");
}

TEST(FingerprintedCatalog, OffersEveryBuiltInWithAValidDescriptor) {
  absl::StatusOr<std::vector<EnvironmentInfo>> catalog = FingerprintedCatalog();
  ASSERT_TRUE(catalog.ok()) << catalog.status();
  std::set<std::string> names;
  for (const EnvironmentInfo& e : *catalog) {
    names.insert(e.name);
    EXPECT_TRUE(ValidateEnvironmentInfo(e).ok()) << e.name << ": " << ValidateEnvironmentInfo(e);
    EXPECT_EQ(e.fingerprint, *EnvironmentFingerprint(e.name));
    for (const EnvParam& p : e.params) EXPECT_FALSE(p.doc.empty()) << e.name << "." << p.name;
  }
  for (const char* name : {"brush", "lq", "mountain-car", "synthetic"}) {
    EXPECT_EQ(names.count(name), 1u) << name;
  }
}

EnvironmentInfo TwoParams() {
  EnvironmentInfo info;
  info.name = "toy";
  info.state_dim = 1;
  info.action_dim = 1;
  info.params = {{.name = "a",
                  .default_value = 1.0,
                  .min = 0.0,
                  .max = 2.0,
                  .min_exclusive = true,
                  .doc = "in (0, 2]"},
                 {.name = "b", .default_value = -5.0, .doc = "any"}};
  return info;
}

TEST(ResolveEnvParams, FillsDefaultsAndChecksRangesNamingTheParameter) {
  const EnvironmentInfo info = TwoParams();
  absl::StatusOr<std::map<std::string, double>> p = ResolveEnvParams(info, {{"a", 2.0}});
  ASSERT_TRUE(p.ok()) << p.status();
  EXPECT_EQ(p->at("a"), 2.0);   // the inclusive upper bound
  EXPECT_EQ(p->at("b"), -5.0);  // the default
  EXPECT_TRUE(ResolveEnvParams(info, {{"b", -1e300}}).ok());

  const struct {
    std::map<std::string, double> params;
    std::string message;
  } cases[] = {
      {{{"a", 0.0}}, "env.params.a: must be finite and in (0, 2], got 0"},  // exclusive bound
      {{{"a", std::nextafter(2.0, 3.0)}}, "env.params.a: must be finite and in (0, 2], got 2"},
      {{{"a", NAN}}, "env.params.a: must be a finite number, got nan"},
      {{{"b", INFINITY}}, "env.params.b: must be a finite number, got inf"},
      {{{"c", 1.0}}, "env.params: unknown parameter 'c' for toy; accepted: a, b"},
  };
  for (const auto& c : cases) {
    const absl::Status s = ResolveEnvParams(info, c.params).status();
    EXPECT_EQ(s.code(), absl::StatusCode::kInvalidArgument) << c.message;
    EXPECT_EQ(s.message(), c.message);
  }
}

TEST(DescribeRange, ReadsAsTheMessagesSayIt) {
  EXPECT_EQ(DescribeRange({.name = "x", .doc = ""}), "any");
  EXPECT_EQ(DescribeRange({.name = "x", .min = 0.0, .doc = ""}), ">= 0");
  EXPECT_EQ(DescribeRange({.name = "x", .min = 0.0, .min_exclusive = true, .doc = ""}), "> 0");
  EXPECT_EQ(DescribeRange({.name = "x", .max = 1.0, .max_exclusive = true, .doc = ""}), "< 1");
  EXPECT_EQ(DescribeRange({.name = "x", .min = -1.0, .max = 1.0, .max_exclusive = true, .doc = ""}),
            "in [-1, 1)");
}

// What a worker may announce: every malformed field is named.
TEST(ValidateEnvironmentInfo, RejectsMalformedDescriptorsNamingTheField) {
  EXPECT_TRUE(ValidateEnvironmentInfo(TwoParams()).ok());
  const struct {
    std::function<void(EnvironmentInfo*)> spoil;
    std::string field;
  } cases[] = {
      {[](EnvironmentInfo* e) { e->name = ""; }, "environment name"},
      {[](EnvironmentInfo* e) { e->name = std::string(129, 'n'); }, "environment name"},
      {[](EnvironmentInfo* e) { e->version = ""; }, "version"},
      {[](EnvironmentInfo* e) { e->state_dim = 0; }, "state_dim"},
      {[](EnvironmentInfo* e) { e->action_dim = kMaxEnvDim + 1; }, "action_dim"},
      {[](EnvironmentInfo* e) { e->defaults.horizon = 0; }, "default_horizon"},
      {[](EnvironmentInfo* e) { e->defaults.discount = NAN; }, "default_discount"},
      {[](EnvironmentInfo* e) { e->params[1].name = "a"; }, "params: 'a' twice"},
      {[](EnvironmentInfo* e) { e->params[0].default_value = 0.0; }, "params.a"},
      {[](EnvironmentInfo* e) { e->params[0].min = 3.0; }, "params.a"},
      {[](EnvironmentInfo* e) { e->params[1].max = NAN; }, "params.b"},
      {[](EnvironmentInfo* e) { e->params.resize(300, e->params[0]); }, "params"},
      {[](EnvironmentInfo* e) {
         e->defaults.default_rbf_centers = {{0.0}, {1.0}};
       },
       "default_rbf_centers"},
      {[](EnvironmentInfo* e) { e->defaults.default_rbf_centers = {{NAN}}; },
       "default_rbf_centers"},
      {[](EnvironmentInfo* e) { e->observation_low = {0.0}; }, "observation bounds"},
      {[](EnvironmentInfo* e) {
         e->observation_low = {0.0, 1.0};
       },
       "observation bounds"},
  };
  for (const auto& c : cases) {
    EnvironmentInfo e = TwoParams();
    c.spoil(&e);
    const absl::Status s = ValidateEnvironmentInfo(e);
    EXPECT_EQ(s.code(), absl::StatusCode::kInvalidArgument) << c.field;
    EXPECT_THAT(s.message(), HasSubstr(c.field));
  }
}

}  // namespace
}  // namespace rpgpe
