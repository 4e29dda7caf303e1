// Which descriptor a job is resolved against (server/environment_catalog.h)
// and how a spec binds to it (common/job_spec.h): one build on offer is
// chosen; among several, the build rule decides (two or more identities beat
// one, then identities in good standing, then identities) and a level tie is
// refused naming each; a pinned fingerprint picks its build; a missing one is
// named with what is offered instead; a bound spec takes its defaults and
// dimensions from the descriptor alone; the descriptor digest covers what the
// coordinator takes from a descriptor and nothing else.
#include "server/environment_catalog.h"

#include <functional>
#include <string>
#include <vector>

#include "common/environment_fingerprint.h"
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
  offer.identities = workers;  // each worker its own identity, none in good standing
  return offer;
}

EnvironmentOffer WithStanding(EnvironmentOffer offer, int in_good_standing) {
  offer.identities_in_good_standing = in_good_standing;
  return offer;
}

// The fingerprint ChooseOffer picks, or its error's message.
std::string Chosen(const std::vector<EnvironmentOffer>& catalog,
                   const std::string& fingerprint = "") {
  absl::StatusOr<EnvironmentInfo> chosen = ChooseOffer(catalog, "a", "", fingerprint);
  return chosen.ok() ? chosen->fingerprint : std::string(chosen.status().message());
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
            "worker y (1 identity, 0 in good standing)");
  EXPECT_THAT(ChooseOffer({}, "a", "").status().message(),
              HasSubstr("nothing (no worker is connected)"));
}

TEST(ChooseOffer, BuildsThatTheRuleCannotTellApartAreRefusedListingEach) {
  // Same version, different fingerprints (another libm, a port, a liar), one
  // identity each: refused even with the version pinned.
  const std::vector<EnvironmentOffer> catalog = {Offer("a", "1", "p1:1", {"x"}),
                                                 Offer("a", "1", "p1:9", {"z"}),
                                                 Offer("a", "2", "p1:5", {"v"})};
  for (const char* version : {"", "1"}) {
    absl::StatusOr<EnvironmentInfo> a = ChooseOffer(catalog, "a", version);
    EXPECT_EQ(a.status().code(), absl::StatusCode::kFailedPrecondition);
    EXPECT_THAT(a.status().message(),
                HasSubstr("env.name: the live workers offer builds of 'a' that the coordinator's "
                          "rule cannot choose between: a version 1 (p1:1) on worker x (1 "
                          "identity, 0 in good standing); a version 1 (p1:9) on worker z"));
    EXPECT_THAT(a.status().message(), HasSubstr("--env-fingerprint"));
    EXPECT_THAT(a.status().message(), HasSubstr("rpgpe workers --evict"));
  }
  // Pinning version 2 picks its single build.
  absl::StatusOr<EnvironmentInfo> a2 = ChooseOffer(catalog, "a", "2");
  ASSERT_TRUE(a2.ok()) << a2.status();
  EXPECT_EQ(a2->fingerprint, "p1:5");
}

TEST(ChooseOffer, TwoIdentitiesBeatOneWhateverItsStanding) {
  // A lone identity announcing another build (whatever it is) neither
  // rewrites nor blocks the build two others offer; in either order.
  const EnvironmentOffer pair = Offer("a", "1", "p1:1", {"x", "y"});
  const EnvironmentOffer lone = WithStanding(Offer("a", "1", "p1:9", {"z"}), 1);
  EXPECT_EQ(Chosen({pair, lone}), "p1:1");
  EXPECT_EQ(Chosen({lone, pair}), "p1:1");
}

TEST(ChooseOffer, StandingThenTheNumberOfIdentitiesDecide) {
  // Between single identities, the one in good standing.
  EXPECT_EQ(
      Chosen({Offer("a", "1", "p1:1", {"x"}), WithStanding(Offer("a", "1", "p1:9", {"z"}), 1)}),
      "p1:9");
  // Between groups: identities in good standing first, then identities.
  const EnvironmentOffer three = WithStanding(Offer("a", "1", "p1:3", {"u", "v", "w"}), 1);
  const EnvironmentOffer two = WithStanding(Offer("a", "1", "p1:2", {"x", "y"}), 2);
  EXPECT_EQ(Chosen({three, two}), "p1:2");
  EXPECT_EQ(Chosen({WithStanding(three, 2), two}), "p1:3");
  EXPECT_THAT(Chosen({WithStanding(Offer("a", "1", "p1:3", {"u", "v"}), 2), two}),
              HasSubstr("cannot choose between"));
}

TEST(ChooseOffer, WorkersOfOneIdentityCountOnce) {
  EnvironmentOffer many = Offer("a", "1", "p1:1", {"x1", "x2", "x3"});
  many.identities = {"x@10.0.0.1"};
  EXPECT_THAT(Chosen({many, Offer("a", "1", "p1:9", {"z"})}), HasSubstr("cannot choose between"));
}

TEST(ChooseOffer, APinnedFingerprintPicksItsBuildAndAnUnknownOneIsNotFound) {
  const std::vector<EnvironmentOffer> catalog = {Offer("a", "1", "p1:1", {"x"}),
                                                 Offer("a", "1", "p1:9", {"z"})};
  EXPECT_EQ(Chosen(catalog, "p1:9"), "p1:9");
  EXPECT_EQ(Chosen(catalog, "p1:1"), "p1:1");
  absl::StatusOr<EnvironmentInfo> none = ChooseOffer(catalog, "a", "", "p1:7");
  EXPECT_EQ(none.status().code(), absl::StatusCode::kNotFound);
  EXPECT_THAT(none.status().message(),
              HasSubstr("env.fingerprint: no live worker offers 'a' with fingerprint 'p1:7'; "
                        "offered: a version 1 (p1:1) on worker x"));
}

TEST(DescriptorDigest, CoversWhatTheCoordinatorTakesFromADescriptorAndNothingElse) {
  const EnvironmentInfo lq = *EnvironmentRegistry::Global().Info("lq");
  const std::string digest = DescriptorDigest(lq);
  EXPECT_THAT(digest, ::testing::MatchesRegex("d1:[0-9a-f]{16}"));
  EXPECT_EQ(DescriptorDigest(lq), digest) << "a pure function";
  const std::vector<std::function<void(EnvironmentInfo*)>> covered = {
      [](EnvironmentInfo* e) { e->name += "x"; },
      [](EnvironmentInfo* e) { e->version += "x"; },
      [](EnvironmentInfo* e) { e->defaults.horizon = 2; },
      [](EnvironmentInfo* e) { e->defaults.discount = 0.5; },
      [](EnvironmentInfo* e) { e->defaults.features = "rbf"; },
      [](EnvironmentInfo* e) { e->defaults.bias = !e->defaults.bias; },
      [](EnvironmentInfo* e) { e->defaults.default_rbf_centers.push_back({0.0}); },
      [](EnvironmentInfo* e) { e->state_dim += 1; },
      [](EnvironmentInfo* e) { e->action_dim += 1; },
      [](EnvironmentInfo* e) { e->observation_low.push_back(-1.0); },
      [](EnvironmentInfo* e) { e->observation_high.push_back(1.0); },
      [](EnvironmentInfo* e) { e->reward_min = -1e9; },
      [](EnvironmentInfo* e) { e->reward_max = 1e9; },
      [](EnvironmentInfo* e) { e->params.push_back({.name = "extra", .doc = ""}); },
      [](EnvironmentInfo* e) { e->params.at(0).default_value += 0.5; },
      [](EnvironmentInfo* e) { e->params.at(0).min = -7.0; },
      [](EnvironmentInfo* e) { e->params.at(0).max = 7.0; },
      [](EnvironmentInfo* e) { e->params.at(0).min_exclusive = !e->params.at(0).min_exclusive; },
      [](EnvironmentInfo* e) { e->params.at(0).max_exclusive = !e->params.at(0).max_exclusive; },
      [](EnvironmentInfo* e) { e->params.at(0).name += "x"; },
  };
  ASSERT_FALSE(lq.params.empty());
  for (size_t i = 0; i < covered.size(); ++i) {
    EnvironmentInfo changed = lq;
    covered[i](&changed);
    EXPECT_NE(DescriptorDigest(changed), digest) << "change " << i;
  }
  // Text for people, and the fingerprint (compared on its own), are not covered.
  EnvironmentInfo text = lq;
  text.description = "something else";
  text.params.at(0).doc = "another doc";
  text.fingerprint = "p1:0123456789abcdef";
  text.digest = "d1:whatever";
  EXPECT_EQ(DescriptorDigest(text), digest);
}

TEST(IsFingerprint, AcceptsWhatFingerprintsLookLike) {
  EXPECT_TRUE(IsFingerprint("p1:0123456789abcdef"));
  EXPECT_TRUE(IsFingerprint("p12:ffffffffffffffff"));
  for (const char* bad :
       {"", "p1:", "p1:0123456789abcdeF", "p1:0123456789abcde", "q1:0123456789abcdef",
        "p:0123456789abcdef", "p1:0123456789abcdef0", "px:0123456789abcdef"}) {
    EXPECT_FALSE(IsFingerprint(bad)) << bad;
  }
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

TEST(OfferMatches, TheDigestMustAgreeUnlessTheJobPredatesDigests) {
  EnvironmentInfo want = Offer("a", "1", "p1:1", {}).descriptor;
  EnvironmentInfo offer = want;
  offer.digest = "d1:0000000000000001";
  EXPECT_TRUE(OfferMatches(offer, want)) << "a job stored before digests binds as before";
  want.digest = "d1:0000000000000001";
  EXPECT_TRUE(OfferMatches(offer, want));
  offer.digest = "d1:0000000000000002";  // same fingerprint, another descriptor
  EXPECT_FALSE(OfferMatches(offer, want));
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
