// Which descriptor a job is resolved against (server/environment_catalog.h)
// and how a spec binds to it (common/job_spec.h): one build on offer is
// chosen, several are refused naming each, a missing one is named with what
// is offered instead, and a bound spec takes its defaults and dimensions
// from the descriptor alone.
#include "server/environment_catalog.h"

#include <string>
#include <vector>

#include "common/job_spec.h"
#include "gmock/gmock.h"
#include "gtest/gtest.h"

namespace rpgpe {
namespace {

using ::testing::HasSubstr;

EnvironmentOffer Offer(const std::string& name, const std::string& version,
                       const std::string& fingerprint, std::vector<std::string> workers) {
  EnvironmentOffer offer;
  offer.descriptor.name = name;
  offer.descriptor.version = version;
  offer.descriptor.fingerprint = fingerprint;
  offer.descriptor.state_dim = 3;
  offer.descriptor.action_dim = 2;
  offer.worker_ids = workers;
  offer.worker_names = workers;
  return offer;
}

TEST(ChooseOffer, TheOneBuildOnOfferIsChosen) {
  const std::vector<EnvironmentOffer> catalog = {Offer("a", "1", "p1:1", {"x"}),
                                                 Offer("b", "2", "p1:2", {"x", "y"})};
  absl::StatusOr<EnvironmentInfo> b = ChooseOffer(catalog, "b", "");
  ASSERT_TRUE(b.ok()) << b.status();
  EXPECT_EQ(b->fingerprint, "p1:2");
  b = ChooseOffer(catalog, "b", "2");
  ASSERT_TRUE(b.ok()) << b.status();
  EXPECT_EQ(b->version, "2");
}

TEST(ChooseOffer, AMissingEnvironmentOrVersionIsNotFoundNamingWhatIsOffered) {
  const std::vector<EnvironmentOffer> catalog = {Offer("a", "1", "p1:1", {"x"}),
                                                 Offer("b", "2", "p1:2", {"y"})};
  absl::StatusOr<EnvironmentInfo> c = ChooseOffer(catalog, "c", "");
  EXPECT_EQ(c.status().code(), absl::StatusCode::kNotFound);
  EXPECT_EQ(c.status().message(), "env.name: no live worker offers 'c'; offered: a, b");
  absl::StatusOr<EnvironmentInfo> b3 = ChooseOffer(catalog, "b", "3");
  EXPECT_EQ(b3.status().code(), absl::StatusCode::kNotFound);
  EXPECT_EQ(b3.status().message(),
            "env.version: no live worker offers 'b' version '3'; offered: b version 2 (p1:2) on "
            "worker y");
  EXPECT_THAT(ChooseOffer({}, "a", "").status().message(),
              HasSubstr("nothing (no worker is connected)"));
}

TEST(ChooseOffer, SeveralBuildsAreRefusedListingEachWithItsWorkers) {
  // Same version, different fingerprints (another libm, a port): refused
  // even with the version pinned.
  const std::vector<EnvironmentOffer> catalog = {Offer("a", "1", "p1:1", {"x", "y"}),
                                                 Offer("a", "1", "p1:9", {"z"}),
                                                 Offer("a", "2", "p1:5", {"v"})};
  for (const char* version : {"", "1"}) {
    absl::StatusOr<EnvironmentInfo> a = ChooseOffer(catalog, "a", version);
    EXPECT_EQ(a.status().code(), absl::StatusCode::kFailedPrecondition);
    EXPECT_THAT(a.status().message(), HasSubstr("env.name: the live workers run different "
                                                "builds of 'a': a version 1 (p1:1) on workers "
                                                "x, y; a version 1 (p1:9) on worker z"));
  }
  // Pinning version 2 picks its single build.
  absl::StatusOr<EnvironmentInfo> a2 = ChooseOffer(catalog, "a", "2");
  ASSERT_TRUE(a2.ok()) << a2.status();
  EXPECT_EQ(a2->fingerprint, "p1:5");
}

TEST(OfferMatches, NameVersionAndFingerprintMustAgree) {
  const EnvironmentInfo want = Offer("a", "1", "p1:1", {}).descriptor;
  EXPECT_TRUE(OfferMatches(Offer("a", "1", "p1:1", {}).descriptor, want));
  EXPECT_FALSE(OfferMatches(Offer("a", "1", "p1:2", {}).descriptor, want));
  EXPECT_FALSE(OfferMatches(Offer("a", "2", "p1:1", {}).descriptor, want));
  EXPECT_FALSE(OfferMatches(Offer("b", "1", "p1:1", {}).descriptor, want));
  EnvironmentInfo local = want;
  local.fingerprint.clear();  // bound to a local descriptor: any fingerprint
  EXPECT_TRUE(OfferMatches(Offer("a", "1", "p1:2", {}).descriptor, local));
}

// An environment only a worker knows (not compiled into this binary).
EnvironmentInfo RemoteOnly() {
  EnvironmentInfo info = Offer("remote-only", "7", "p1:abc", {}).descriptor;
  info.defaults.horizon = 33;
  info.defaults.discount = 0.5;
  EnvParam gain;
  gain.name = "gain";
  gain.default_value = 1.0;
  gain.min = 0.0;
  gain.min_exclusive = true;
  info.params = {gain};
  return info;
}

TEST(BindEnvironment, ASpecResolvedAgainstADescriptorTakesItsDefaultsAndDimensions) {
  JobRequest request;
  request.env.name = "remote-only";
  request.policy.kind = "mlp";
  request.policy.hidden = {4};
  const EnvironmentInfo env = RemoteOnly();
  absl::StatusOr<JobSpec> spec = ResolveJobSpec(request, &env);
  ASSERT_TRUE(spec.ok()) << spec.status();
  EXPECT_EQ(spec->problem.horizon, 33);
  EXPECT_EQ(spec->problem.discount, 0.5);
  EXPECT_EQ(spec->environment.fingerprint, "p1:abc");
  // identity features of 3 states, 4 hidden units, 2 actions: 3*4+4 + 4*2+2.
  absl::StatusOr<int> d = ParameterDimension(*spec);
  ASSERT_TRUE(d.ok()) << d.status();
  EXPECT_EQ(*d, 26);
  EXPECT_EQ(RequestFor(*spec).env_version, "7");

  request.env.params["gain"] = 0.0;
  EXPECT_EQ(ResolveJobSpec(request, &env).status().message(),
            "env.params.gain: must be finite and > 0, got 0");
  request.env.params = {{"other", 1.0}};
  EXPECT_THAT(ResolveJobSpec(request, &env).status().message(),
              HasSubstr("env.params: unknown parameter 'other'"));
}

TEST(BindEnvironment, AnUnboundSpecIsCheckedWithoutItsEnvironmentAndBindsLater) {
  JobRequest request;
  request.env.name = "remote-only";
  request.env_version = "7";
  request.samples = 0;
  EXPECT_EQ(ResolveJobSpec(request, nullptr).status().message(),
            "samples: must be in [1, 1000000], got 0");
  request.samples = 4;
  request.horizon = 0;
  EXPECT_EQ(ResolveJobSpec(request, nullptr).status().message(),
            "horizon: must be in [1, 1000000], got 0");
  request.horizon.reset();
  absl::StatusOr<JobSpec> unbound = ResolveJobSpec(request, nullptr);
  ASSERT_TRUE(unbound.ok()) << unbound.status();
  EXPECT_TRUE(unbound->environment.name.empty());
  EXPECT_THAT(ValidateJobSpec(*unbound).message(), HasSubstr("env.name: the job is not bound"));

  EnvironmentInfo other_version = RemoteOnly();
  other_version.version = "8";
  JobSpec spec = *unbound;
  EXPECT_THAT(BindEnvironment(other_version, &spec).message(),
              HasSubstr("env.version: the job asks for 'remote-only' version '7'"));
  EXPECT_TRUE(spec.environment.name.empty());  // unchanged on error
  ASSERT_TRUE(BindEnvironment(RemoteOnly(), &spec).ok());
  EXPECT_EQ(spec.problem.horizon, 33);
  EXPECT_TRUE(ValidateJobSpec(spec).ok());
}

}  // namespace
}  // namespace rpgpe
