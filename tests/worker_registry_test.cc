// WorkerRegistry: workers joining and leaving with their sessions, liveness
// and expiry at exactly the timeout (which also closes the session), the
// generation counter and the change listener, and the quarantine of
// identities that keep failing. Time is a ManualClock advanced by hand, so
// nothing here sleeps.
#include "server/worker_registry.h"

#include <cstdint>
#include <memory>
#include <optional>
#include <set>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "gmock/gmock.h"
#include "gtest/gtest.h"
#include "server/clock.h"
#include "server/worker_slots.h"

namespace rpgpe {
namespace {

using ::testing::ElementsAre;
using ::testing::HasSubstr;
using ::testing::IsEmpty;
using ::testing::UnorderedElementsAre;

constexpr int64_t kTimeoutMs = 1000;
constexpr int64_t kQuarantineMs = 60'000;

// A clock that moves only when told to.
class ManualClock : public Clock {
 public:
  int64_t NowUnixMs() override { return kUnixEpochOffsetMs + now_ms_; }
  int64_t MonotonicMs() override { return now_ms_; }
  void Advance(int64_t ms) { now_ms_ += ms; }

  static constexpr int64_t kUnixEpochOffsetMs = 1'700'000'000'000;

 private:
  int64_t now_ms_ = 5'000;  // not 0, so "unset" and "at start" differ
};

// A session that only records being closed.
class FakeChannel : public WorkerChannel {
 public:
  uint64_t SendChunk(const std::string&, const RolloutBatch&, int64_t, ChunkDone done) override {
    done(absl::UnavailableError("fake"));
    return 0;
  }
  void CancelChunk(uint64_t) override {}
  void Close(const std::string& reason) override { closed.push_back(reason); }
  std::vector<std::string> closed;
};

std::vector<std::string> Ids(const std::vector<WorkerEntry>& workers) {
  std::vector<std::string> ids;
  for (const WorkerEntry& w : workers) ids.push_back(w.id);
  return ids;
}

WorkerRegistryOptions Options() {
  WorkerRegistryOptions o;
  o.heartbeat_timeout_ms = kTimeoutMs;
  o.quarantine_after = 3;
  o.quarantine_ms = kQuarantineMs;
  return o;
}

class WorkerRegistryTest : public ::testing::Test {
 protected:
  // A worker named `name` whose session comes from `address`; its identity
  // is name@host.
  std::string Join(const std::string& address, int threads, const std::string& name,
                   std::shared_ptr<FakeChannel> channel = nullptr) {
    const std::string host = address.substr(0, address.rfind(':'));
    return registry_.Add(WorkerHello{name, threads, "0.1.0", {}}, address, name + "@" + host,
                         channel ? channel : std::make_shared<FakeChannel>());
  }

  ManualClock clock_;
  WorkerRegistry registry_{&clock_, Options()};
};

TEST_F(WorkerRegistryTest, JoinedWorkerIsListedWithItsDetails) {
  const std::string id = Join("10.0.0.1:7000", 4, "host-a");

  EXPECT_EQ(id, "w-1");
  EXPECT_TRUE(registry_.Contains(id));
  const std::vector<WorkerEntry> workers = registry_.List();
  ASSERT_EQ(workers.size(), 1u);
  const WorkerEntry& w = workers[0];
  EXPECT_EQ(w.id, id);
  EXPECT_EQ(w.address, "10.0.0.1:7000");
  EXPECT_EQ(w.threads, 4);
  EXPECT_EQ(w.name, "host-a");
  EXPECT_EQ(w.version, "0.1.0");
  EXPECT_EQ(w.identity, "host-a@10.0.0.1");
  EXPECT_EQ(w.registered_ms, 5'000);
  EXPECT_EQ(w.last_heartbeat_ms, 5'000);
  EXPECT_EQ(w.last_heartbeat_unix_ms, ManualClock::kUnixEpochOffsetMs + 5'000);
  EXPECT_EQ(w.chunks_done, 0);
  EXPECT_EQ(w.chunks_failed, 0);
  EXPECT_EQ(w.rollouts_done, 0);
  EXPECT_FALSE(w.quarantined);
  EXPECT_EQ(w.consecutive_failures, 0);
}

TEST_F(WorkerRegistryTest, EverySessionGetsItsOwnId) {
  const std::string a = Join("10.0.0.1:7000", 1, "a");
  const std::string b = Join("10.0.0.1:7001", 1, "a");  // the same worker, reconnected

  EXPECT_NE(a, b);
  EXPECT_THAT(Ids(registry_.List()), UnorderedElementsAre(a, b));
}

TEST_F(WorkerRegistryTest, ThreadsBelowOneCountAsOne) {
  const std::string id = Join("10.0.0.1:7000", 0, "a");
  EXPECT_EQ(registry_.Get(id)->threads, 1);
}

TEST_F(WorkerRegistryTest, GetOfUnknownIdIsEmpty) {
  EXPECT_FALSE(registry_.Get("w-42").has_value());
  EXPECT_FALSE(registry_.Contains("w-42"));
}

TEST_F(WorkerRegistryTest, TouchRecordsTheTime) {
  const std::string id = Join("10.0.0.1:7000", 1, "a");
  clock_.Advance(300);

  ASSERT_TRUE(registry_.Touch(id).ok());

  EXPECT_EQ(registry_.Get(id)->last_heartbeat_ms, 5'300);
  EXPECT_EQ(registry_.Get(id)->last_heartbeat_unix_ms, ManualClock::kUnixEpochOffsetMs + 5'300);
  EXPECT_EQ(registry_.Get(id)->registered_ms, 5'000);
}

TEST_F(WorkerRegistryTest, MessagesKeepAWorkerAliveLongPastTheTimeout) {
  const std::string id = Join("10.0.0.1:7000", 1, "a");
  for (int i = 0; i < 10; ++i) {
    clock_.Advance(kTimeoutMs - 1);
    ASSERT_TRUE(registry_.Touch(id).ok());
    EXPECT_THAT(registry_.ExpireStale(), IsEmpty());
  }
  EXPECT_TRUE(registry_.Contains(id));
}

TEST_F(WorkerRegistryTest,
       ExpiresExactlyWhenTheLastMessageIsOlderThanTheTimeoutAndClosesTheSession) {
  auto channel = std::make_shared<FakeChannel>();
  const std::string id = Join("10.0.0.1:7000", 1, "a", channel);
  clock_.Advance(400);
  ASSERT_TRUE(registry_.Touch(id).ok());  // last message at 5400

  clock_.Advance(kTimeoutMs);  // age == timeout: not older yet
  EXPECT_THAT(registry_.ExpireStale(), IsEmpty());
  EXPECT_TRUE(registry_.Contains(id));
  EXPECT_THAT(channel->closed, IsEmpty());

  clock_.Advance(1);  // age == timeout + 1
  EXPECT_THAT(registry_.ExpireStale(), ElementsAre(id));
  EXPECT_FALSE(registry_.Contains(id));
  EXPECT_THAT(registry_.List(), IsEmpty());
  ASSERT_EQ(channel->closed.size(), 1u);
  EXPECT_THAT(channel->closed[0], HasSubstr("no message"));
}

TEST_F(WorkerRegistryTest, ExpireStaleDropsOnlyTheStaleWorkers) {
  const std::string stale = Join("10.0.0.1:7000", 1, "a");
  clock_.Advance(600);
  const std::string fresh = Join("10.0.0.2:7000", 1, "b");
  clock_.Advance(kTimeoutMs - 600 + 1);  // stale: age timeout + 1; fresh: age 401

  EXPECT_THAT(registry_.ExpireStale(), ElementsAre(stale));
  EXPECT_THAT(Ids(registry_.List()), ElementsAre(fresh));
}

TEST_F(WorkerRegistryTest, TouchOfUnknownExpiredOrRemovedIdIsNotFoundAndRevivesNothing) {
  EXPECT_EQ(registry_.Touch("w-7").code(), absl::StatusCode::kNotFound);
  const std::string expired = Join("10.0.0.1:7000", 1, "a");
  clock_.Advance(kTimeoutMs + 1);
  ASSERT_THAT(registry_.ExpireStale(), ElementsAre(expired));
  EXPECT_EQ(registry_.Touch(expired).code(), absl::StatusCode::kNotFound);
  EXPECT_FALSE(registry_.Contains(expired));
  const std::string removed = Join("10.0.0.1:7001", 1, "a");
  registry_.Remove(removed, "the session ended");
  EXPECT_EQ(registry_.Touch(removed).code(), absl::StatusCode::kNotFound);
}

TEST_F(WorkerRegistryTest, CatalogGroupsOffersByNameVersionAndFingerprint) {
  auto hello = [](const std::string& name, std::vector<EnvironmentInfo> envs) {
    return WorkerHello{name, 1, "0.1.0", std::move(envs)};
  };
  auto env = [](const std::string& name, const std::string& version,
                const std::string& fingerprint) {
    EnvironmentInfo e;
    e.name = name;
    e.version = version;
    e.fingerprint = fingerprint;
    return e;
  };
  const std::string a = registry_.Add(hello("a", {env("lq", "1", "p1:x"), env("mc", "1", "p1:m")}),
                                      "10.0.0.1:1", "a@10.0.0.1", std::make_shared<FakeChannel>());
  const std::string b = registry_.Add(hello("b", {env("lq", "1", "p1:x")}), "10.0.0.2:1",
                                      "b@10.0.0.2", std::make_shared<FakeChannel>());
  const std::string c = registry_.Add(hello("c", {env("lq", "1", "p1:y"), env("lq", "2", "p1:x")}),
                                      "10.0.0.3:1", "c@10.0.0.3", std::make_shared<FakeChannel>());
  const std::vector<EnvironmentOffer> catalog = registry_.Catalog();
  ASSERT_EQ(catalog.size(), 4u);
  EXPECT_EQ(catalog[0].descriptor.fingerprint, "p1:x");  // lq 1 p1:x
  EXPECT_EQ(catalog[0].worker_ids, (std::vector<std::string>{a, b}));
  EXPECT_EQ(catalog[0].worker_names, (std::vector<std::string>{"a", "b"}));
  EXPECT_EQ(catalog[1].descriptor.fingerprint, "p1:y");  // lq 1 p1:y
  EXPECT_EQ(catalog[1].worker_ids, (std::vector<std::string>{c}));
  EXPECT_EQ(catalog[2].descriptor.version, "2");  // lq 2
  EXPECT_EQ(catalog[3].descriptor.name, "mc");
  EXPECT_EQ(registry_.Get(a)->environments, (std::vector<std::string>{"lq@1", "mc@1"}));

  // A quarantined worker's offers count only when asked for.
  registry_.Quarantine(b, "test");
  EXPECT_EQ(registry_.Catalog(/*include_quarantined=*/false)[0].worker_ids,
            (std::vector<std::string>{a}));
  EXPECT_EQ(registry_.Catalog()[0].worker_ids, (std::vector<std::string>{a, b}));
  registry_.Remove(a, "test");
  registry_.Remove(b, "test");
  registry_.Remove(c, "test");
  EXPECT_TRUE(registry_.Catalog().empty());
}

TEST_F(WorkerRegistryTest, AnotherHostCountsWhileLiveNotLongQuarantinedOrLeftWithinTheMemory) {
  // What BatchEvaluation asks before two answers of one host verify each
  // other: could a worker of another machine that offers the environment
  // verify them, now or soon?
  EnvironmentInfo lq, mc;
  lq.name = "lq";
  lq.version = "1";
  lq.fingerprint = "p1:x";
  mc.name = "mountain-car";
  mc.version = "1";
  mc.fingerprint = "p1:y";
  auto join = [&](const std::string& name, const std::string& host, const EnvironmentInfo& e) {
    return registry_.Add(WorkerHello{name, 1, "0.1.0", {e}}, host + ":7000", name + "@" + host,
                         std::make_shared<FakeChannel>());
  };
  RegistrySlots slots(&registry_, 1);
  const int64_t memory_ms = WorkerRegistryOptions().host_memory_ms;
  ASSERT_GT(memory_ms, 1000);
  join("liar", "10.0.0.7", lq);
  const std::string honest = join("honest", "10.0.0.1", lq);
  join("other-env", "10.0.0.2", mc);
  EXPECT_TRUE(slots.OtherHostOffers("10.0.0.7", &lq, {}));
  EXPECT_TRUE(slots.OtherHostOffers("10.0.0.7", nullptr, {})) << "any environment";
  EXPECT_FALSE(slots.OtherHostOffers("10.0.0.2", &mc, {})) << "only its own host offers it";
  EXPECT_TRUE(slots.OtherHostOffers("10.0.0.1", &lq, {})) << "the liar's host offers it too";
  EXPECT_FALSE(slots.OtherHostOffers("10.0.0.7", &lq, {honest})) << "it is excepted";
  // Quarantined for a short while: it will be back to verify.
  ASSERT_TRUE(registry_.QuarantineIdentity(honest, "test", 1000).ok());
  EXPECT_TRUE(slots.OtherHostOffers("10.0.0.7", &lq, {}));
  // Quarantined for longer than the memory (caught lying): not waited for.
  ASSERT_TRUE(registry_.QuarantineIdentity(honest, "test", memory_ms).ok());
  EXPECT_FALSE(slots.OtherHostOffers("10.0.0.7", &lq, {}));
  registry_.Release(honest);
  EXPECT_TRUE(slots.OtherHostOffers("10.0.0.7", &lq, {}));
  // Left: remembered for the memory's length, then forgotten.
  registry_.Remove(honest, "test");
  EXPECT_TRUE(slots.OtherHostOffers("10.0.0.7", &lq, {}));
  clock_.Advance(memory_ms - 1);
  EXPECT_TRUE(slots.OtherHostOffers("10.0.0.7", &lq, {}));
  clock_.Advance(1);
  EXPECT_FALSE(slots.OtherHostOffers("10.0.0.7", &lq, {}));
  // A worker dropped for silence is remembered as one that left.
  join("silent", "10.0.0.3", lq);
  clock_.Advance(kTimeoutMs + 1);
  registry_.ExpireStale();
  EXPECT_TRUE(registry_.List().empty());
  EXPECT_TRUE(slots.OtherHostOffers("10.0.0.7", &lq, {}));
  clock_.Advance(memory_ms);
  EXPECT_FALSE(slots.OtherHostOffers("10.0.0.7", &lq, {}));
  // Caught lying (a long quarantine) and gone: not waited for either.
  const std::string caught = join("caught", "10.0.0.4", lq);
  ASSERT_TRUE(registry_.QuarantineIdentity(caught, "test", memory_ms).ok());
  registry_.Remove(caught, "test");
  EXPECT_FALSE(slots.OtherHostOffers("10.0.0.7", &lq, {}));
}

TEST_F(WorkerRegistryTest, TheSharedCatalogIsMadeOncePerChangeAndOncePerQuarantineEnd) {
  EnvironmentInfo lq;
  lq.name = "lq";
  lq.version = "1";
  lq.fingerprint = "p1:x";
  auto join = [&](const std::string& name, const std::string& host) {
    return registry_.Add(WorkerHello{name, 1, "0.1.0", {lq}}, host + ":7000", name + "@" + host,
                         std::make_shared<FakeChannel>());
  };
  const std::string a = join("a", "10.0.0.1");
  const std::string b = join("b", "10.0.0.2");
  auto trusted = registry_.CatalogShared(/*include_quarantined=*/false);
  auto all = registry_.CatalogShared();
  EXPECT_EQ(registry_.CatalogShared(false), trusted) << "made again with nothing changed";
  EXPECT_EQ(registry_.CatalogShared(), all);
  ASSERT_EQ(trusted->size(), 1u);
  EXPECT_EQ((*trusted)[0].worker_ids, registry_.Catalog(false)[0].worker_ids);
  // A worker joins: a new catalog that has it.
  const std::string c = join("c", "10.0.0.3");
  ASSERT_NE(registry_.CatalogShared(false), trusted);
  trusted = registry_.CatalogShared(false);
  ASSERT_EQ(trusted->size(), 1u);
  EXPECT_EQ((*trusted)[0].worker_ids, (std::vector<std::string>{a, b, c}));
  // A quarantine: the trusted catalog leaves b out, the whole one keeps it.
  registry_.Quarantine(b, "test");
  EXPECT_EQ((*registry_.CatalogShared(false))[0].worker_ids, (std::vector<std::string>{a, c}));
  EXPECT_EQ((*registry_.CatalogShared())[0].worker_ids, (std::vector<std::string>{a, b, c}));
  // Its end brings b back at once, before anything bumps the generation.
  const int64_t generation = registry_.generation();
  clock_.Advance(kQuarantineMs + 1);
  EXPECT_EQ(registry_.generation(), generation);
  EXPECT_EQ((*registry_.CatalogShared(false))[0].worker_ids, (std::vector<std::string>{a, b, c}));
  EXPECT_EQ(registry_.Catalog(false)[0].worker_ids, (std::vector<std::string>{a, b, c}));
}

TEST_F(WorkerRegistryTest, CatalogSplitsBuildsByDigestAndCountsDistinctIdentities) {
  EnvironmentInfo lq;
  lq.name = "lq";
  lq.fingerprint = "p1:x";
  lq.digest = "d1:1";
  EnvironmentInfo poisoned = lq;
  poisoned.digest = "d1:2";  // same fingerprint, another descriptor
  const std::string a1 = registry_.Add(WorkerHello{"a", 1, "", {lq}}, "10.0.0.1:1", "a@10.0.0.1",
                                       std::make_shared<FakeChannel>());
  const std::string a2 = registry_.Add(WorkerHello{"a", 1, "", {lq}}, "10.0.0.1:2", "a@10.0.0.1",
                                       std::make_shared<FakeChannel>());
  const std::string e = registry_.Add(WorkerHello{"evil", 1, "", {poisoned}}, "10.0.0.9:1",
                                      "evil@10.0.0.9", std::make_shared<FakeChannel>());
  const std::vector<EnvironmentOffer> catalog = registry_.Catalog();
  ASSERT_EQ(catalog.size(), 2u);
  EXPECT_EQ(catalog[0].descriptor.digest, "d1:1");
  EXPECT_EQ(catalog[0].worker_ids, (std::vector<std::string>{a1, a2}));
  EXPECT_THAT(catalog[0].identities, ElementsAre("a@10.0.0.1"));  // two workers, one identity
  EXPECT_EQ(catalog[0].identities_in_good_standing, 1);           // no probation here
  EXPECT_EQ(catalog[1].descriptor.digest, "d1:2");
  EXPECT_THAT(catalog[1].identities, ElementsAre("evil@10.0.0.9"));
  EXPECT_EQ(catalog[1].worker_ids, (std::vector<std::string>{e}));
}

TEST(WorkerRegistryProbation, ANewIdentityOwesVerifiedChunksOfAnotherIdentity) {
  ManualClock clock;
  WorkerRegistryOptions options = Options();
  options.probation_chunks = 2;
  WorkerRegistry registry(&clock, options);
  EnvironmentInfo lq;
  lq.name = "lq";
  const std::string a = registry.Add(WorkerHello{"a", 1, "", {lq}}, "10.0.0.1:1", "a@10.0.0.1",
                                     std::make_shared<FakeChannel>());
  EXPECT_TRUE(registry.OnProbation(a));
  EXPECT_EQ(registry.Get(a)->probation_remaining, 2);
  EXPECT_EQ(registry.Catalog()[0].identities_in_good_standing, 0);
  // Answered chunks alone do not end it.
  registry.RecordChunk(a, true, 10);
  EXPECT_TRUE(registry.OnProbation(a));
  // Nor a verification by a worker of the same identity.
  const std::string twin = registry.Add(WorkerHello{"a", 1, "", {}}, "10.0.0.1:9", "a@10.0.0.1",
                                        std::make_shared<FakeChannel>());
  registry.CreditVerified(a, twin);
  EXPECT_EQ(registry.Get(a)->probation_remaining, 2);
  registry.Remove(twin, "test");
  const std::string b = registry.Add(WorkerHello{"b", 1, "", {}}, "10.0.0.2:1", "b@10.0.0.2",
                                     std::make_shared<FakeChannel>());
  registry.CreditVerified(a, b);
  EXPECT_EQ(registry.Get(a)->probation_remaining, 1);
  registry.CreditVerified(a, b);
  EXPECT_FALSE(registry.OnProbation(a));
  EXPECT_EQ(registry.Get(a)->probation_remaining, 0);
  EXPECT_EQ(registry.Catalog()[0].identities_in_good_standing, 1);
  // Standing belongs to the identity: a reconnect keeps it, a new name has none.
  registry.Remove(a, "test");
  const std::string again = registry.Add(WorkerHello{"a", 1, "", {lq}}, "10.0.0.1:2", "a@10.0.0.1",
                                         std::make_shared<FakeChannel>());
  EXPECT_FALSE(registry.OnProbation(again));
  const std::string renamed = registry.Add(WorkerHello{"a2", 1, "", {lq}}, "10.0.0.1:3",
                                           "a2@10.0.0.1", std::make_shared<FakeChannel>());
  EXPECT_TRUE(registry.OnProbation(renamed));
  // A quarantine starts the probation again.
  registry.Quarantine(again, "test");
  ASSERT_FALSE(registry.Release("a@10.0.0.1").empty());
  EXPECT_TRUE(registry.OnProbation(again));
  EXPECT_FALSE(registry.OnProbation("w-unknown"));
}

TEST_F(WorkerRegistryTest, AnOperatorQuarantinesByIdOrIdentityForAGivenTime) {
  const std::string a = Join("10.0.0.1:1", 1, "a");
  absl::StatusOr<std::string> identity = registry_.QuarantineIdentity(a, "by hand", 5'000);
  ASSERT_TRUE(identity.ok()) << identity.status();
  EXPECT_EQ(*identity, "a@10.0.0.1");
  EXPECT_TRUE(registry_.IsQuarantined(a));
  EXPECT_EQ(registry_.Get(a)->quarantine_reason, "by hand");
  clock_.Advance(4'999);
  EXPECT_TRUE(registry_.IsQuarantined(a));
  clock_.Advance(1);  // the operator's 5 s, not the registry's 60 s
  EXPECT_FALSE(registry_.IsQuarantined(a));
  // An identity with no live worker (yet) can be quarantined too; its worker
  // joins quarantined.
  ASSERT_TRUE(registry_.QuarantineIdentity("b@10.0.0.2", "pre-emptive", 0).ok());
  const std::string b = Join("10.0.0.2:1", 1, "b");
  EXPECT_TRUE(registry_.IsQuarantined(b));
  EXPECT_EQ(registry_.Quarantined().size(), 1u);
  EXPECT_EQ(registry_.Quarantined()[0].until_unix_ms, clock_.NowUnixMs() + kQuarantineMs);
  // Bad input names the field.
  EXPECT_THAT(registry_.QuarantineIdentity("", "x", 0).status().message(), HasSubstr("worker:"));
  EXPECT_THAT(registry_.QuarantineIdentity(a, "x", -1).status().message(),
              HasSubstr("duration_ms: in [0, "));
}

TEST_F(WorkerRegistryTest, EvictionQuarantinesTheIdentityClosesTheSessionAndOutlastsAReconnect) {
  auto channel = std::make_shared<FakeChannel>();
  const std::string a = Join("10.0.0.1:1", 1, "a", channel);
  absl::StatusOr<std::string> identity = registry_.Evict(a, "lying", 0);
  ASSERT_TRUE(identity.ok()) << identity.status();
  EXPECT_EQ(*identity, "a@10.0.0.1");
  EXPECT_FALSE(registry_.Contains(a));
  ASSERT_EQ(channel->closed.size(), 1u);
  EXPECT_THAT(channel->closed[0], HasSubstr("evicted by an operator: lying"));
  const std::string back = Join("10.0.0.1:2", 1, "a");
  EXPECT_TRUE(registry_.IsQuarantined(back));
  EXPECT_THAT(Ids(registry_.Available()), IsEmpty());
  absl::StatusOr<std::string> unknown = registry_.Evict("w-nobody", "x", 0);
  EXPECT_EQ(unknown.status().code(), absl::StatusCode::kNotFound);
  EXPECT_THAT(unknown.status().message(), HasSubstr("worker: no live worker has the id"));
}

TEST(WorkerRegistryIncarnation, RegistriesWithFreshPrefixesNeverShareIds) {
  ManualClock clock;
  const std::string prefix_a = WorkerRegistry::NewIncarnationPrefix();
  const std::string prefix_b = WorkerRegistry::NewIncarnationPrefix();
  ASSERT_NE(prefix_a, prefix_b);  // 32 random bits: a collision here is a 2^-32 event
  WorkerRegistry a(&clock, Options(), prefix_a);
  WorkerRegistry b(&clock, Options(), prefix_b);
  const std::string id = a.Add({"x", 1, "", {}}, "10.0.0.1:7000", "x@10.0.0.1", nullptr);
  EXPECT_EQ(id, prefix_a + "1");
  b.Add({"y", 1, "", {}}, "10.0.0.2:7000", "y@10.0.0.2", nullptr);
  EXPECT_FALSE(b.Contains(id));
  EXPECT_EQ(b.Touch(id).code(), absl::StatusCode::kNotFound);
}

TEST_F(WorkerRegistryTest, RemoveOfUnknownIdIsANoOp) {
  const std::string id = Join("10.0.0.1:7000", 1, "a");
  const int64_t generation = registry_.generation();

  registry_.Remove("w-99", "never existed");

  EXPECT_EQ(registry_.generation(), generation);
  EXPECT_THAT(Ids(registry_.List()), ElementsAre(id));
}

TEST_F(WorkerRegistryTest, RecordChunkCountsSuccessesFailuresAndRollouts) {
  const std::string id = Join("10.0.0.1:7000", 1, "a");

  registry_.RecordChunk(id, true, 10);
  registry_.RecordChunk(id, true, 3);
  registry_.RecordChunk(id, false, 0);
  registry_.RecordChunk("w-99", true, 100);  // unknown: ignored

  const WorkerEntry entry = *registry_.Get(id);
  EXPECT_EQ(entry.chunks_done, 2);
  EXPECT_EQ(entry.chunks_failed, 1);
  EXPECT_EQ(entry.rollouts_done, 13);
}

TEST_F(WorkerRegistryTest, ConsecutiveFailuresQuarantineTheIdentityAndASuccessResetsThem) {
  const std::string id = Join("10.0.0.1:7000", 1, "bad");
  const std::string other = Join("10.0.0.2:7000", 1, "good");
  EXPECT_FALSE(registry_.RecordFailure(id, "job-1", "e1"));
  EXPECT_FALSE(registry_.RecordFailure(id, "job-1", "e2"));
  registry_.RecordChunk(id, true, 1);  // a success in between
  EXPECT_EQ(registry_.Get(id)->consecutive_failures, 0);
  EXPECT_FALSE(registry_.RecordFailure(id, "job-1", "e3"));
  EXPECT_FALSE(registry_.RecordFailure(id, "job-1", "e4"));
  EXPECT_TRUE(registry_.RecordFailure(id, "job-1", "e5"));  // the third in a row

  EXPECT_TRUE(registry_.IsQuarantined(id));
  EXPECT_FALSE(registry_.IsQuarantined(other));
  EXPECT_THAT(Ids(registry_.Available()), ElementsAre(other));
  EXPECT_THAT(Ids(registry_.List()), UnorderedElementsAre(id, other));  // still listed
  const WorkerEntry entry = *registry_.Get(id);
  EXPECT_TRUE(entry.quarantined);
  EXPECT_THAT(entry.quarantine_reason, HasSubstr("3 consecutive failures"));
  EXPECT_THAT(entry.quarantine_reason, HasSubstr("e5"));
  EXPECT_EQ(entry.quarantined_until_unix_ms,
            ManualClock::kUnixEpochOffsetMs + 5'000 + kQuarantineMs);
  ASSERT_EQ(registry_.Quarantined().size(), 1u);
  EXPECT_EQ(registry_.Quarantined()[0].identity, "bad@10.0.0.1");
}

TEST_F(WorkerRegistryTest, OneJobAloneQuarantinesAtMostOneIdentity) {
  const std::string a = Join("10.0.0.1:7000", 1, "a");
  const std::string b = Join("10.0.0.2:7000", 1, "b");
  for (int i = 0; i < 2; ++i) EXPECT_FALSE(registry_.RecordFailure(a, "job-slow", "e"));
  EXPECT_TRUE(registry_.RecordFailure(a, "job-slow", "e"));  // the job's first: quarantined
  // The same job's failures on another identity keep counting but do not
  // quarantine it: the job is the likelier culprit than a second worker.
  for (int i = 0; i < 5; ++i) EXPECT_FALSE(registry_.RecordFailure(b, "job-slow", "e"));
  EXPECT_FALSE(registry_.IsQuarantined(b));
  EXPECT_EQ(registry_.Get(b)->consecutive_failures, 5);
  // A second job agreeing quarantines it.
  EXPECT_TRUE(registry_.RecordFailure(b, "job-other", "e"));
  EXPECT_TRUE(registry_.IsQuarantined(b));
}

TEST_F(WorkerRegistryTest, AJobsQuarantineThatEndedNoLongerHoldsBackTheNext) {
  const std::string a = Join("10.0.0.1:7000", 1, "a");
  const std::string b = Join("10.0.0.2:7000", 1, "b");
  for (int i = 0; i < 3; ++i) registry_.RecordFailure(a, "job-1", "e");
  ASSERT_TRUE(registry_.IsQuarantined(a));
  ASSERT_FALSE(registry_.Release(a).empty());
  for (int i = 0; i < 2; ++i) EXPECT_FALSE(registry_.RecordFailure(b, "job-1", "e"));
  EXPECT_TRUE(registry_.RecordFailure(b, "job-1", "e"));
}

TEST_F(WorkerRegistryTest, AReconnectDoesNotShedTheQuarantine) {
  const std::string id = Join("10.0.0.1:7000", 1, "bad");
  registry_.Quarantine(id, "disagreed with two workers");
  registry_.Remove(id, "the session ended");
  // Same name, same host, new session (new port, new id).
  const std::string again = Join("10.0.0.1:7777", 1, "bad");
  EXPECT_NE(again, id);
  EXPECT_TRUE(registry_.IsQuarantined(again));
  EXPECT_THAT(registry_.Available(), IsEmpty());
  // Another name on the same host is another identity.
  const std::string other = Join("10.0.0.1:7778", 1, "good");
  EXPECT_THAT(Ids(registry_.Available()), ElementsAre(other));
}

TEST_F(WorkerRegistryTest, FailuresCountPerIdentityAcrossReconnects) {
  std::string id = Join("10.0.0.1:7000", 1, "flaky");
  registry_.RecordFailure(id, "job-1", "e1");
  registry_.RecordFailure(id, "job-1", "e2");
  registry_.Remove(id, "left");
  id = Join("10.0.0.1:7001", 1, "flaky");
  EXPECT_EQ(registry_.Get(id)->consecutive_failures, 2);
  EXPECT_TRUE(registry_.RecordFailure(id, "job-1", "e3"));
}

TEST_F(WorkerRegistryTest, QuarantineEndsAfterItsTimeOrOnRelease) {
  const std::string a = Join("10.0.0.1:7000", 1, "a");
  const std::string b = Join("10.0.0.2:7000", 1, "b");
  registry_.Quarantine(a, "x");
  registry_.Quarantine(b, "y");
  // Release by id (its identity is released) and by identity.
  EXPECT_THAT(registry_.Release(a), ElementsAre("a@10.0.0.1"));
  EXPECT_FALSE(registry_.IsQuarantined(a));
  EXPECT_THAT(registry_.Release("a@10.0.0.1"), IsEmpty());  // nothing left to release
  clock_.Advance(kQuarantineMs - 1);
  ASSERT_TRUE(registry_.Touch(b).ok());
  registry_.ExpireStale();
  EXPECT_TRUE(registry_.IsQuarantined(b));
  clock_.Advance(1);
  ASSERT_TRUE(registry_.Touch(b).ok());
  registry_.ExpireStale();
  EXPECT_FALSE(registry_.IsQuarantined(b));
  EXPECT_EQ(registry_.Get(b)->consecutive_failures, 0);
  EXPECT_THAT(registry_.Quarantined(), IsEmpty());
}

TEST_F(WorkerRegistryTest, GenerationIncreasesOnEveryChangeAndOnlyThen) {
  int64_t generation = registry_.generation();
  auto changed = [&] {
    const int64_t now = registry_.generation();
    const bool increased = now > generation;
    generation = now;
    return increased;
  };

  const std::string a = Join("10.0.0.1:7000", 1, "a");
  EXPECT_TRUE(changed()) << "join";
  const std::string b = Join("10.0.0.2:7000", 1, "b");
  EXPECT_TRUE(changed()) << "second join";

  clock_.Advance(100);
  ASSERT_TRUE(registry_.Touch(b).ok());
  EXPECT_FALSE(changed()) << "touch";
  registry_.RecordChunk(b, true, 1);
  EXPECT_FALSE(changed()) << "record chunk";
  EXPECT_THAT(registry_.ExpireStale(), IsEmpty());
  EXPECT_FALSE(changed()) << "expiry that drops nothing";
  registry_.Quarantine(b, "x");
  EXPECT_TRUE(changed()) << "quarantine";
  registry_.Release(b);
  EXPECT_TRUE(changed()) << "release";

  registry_.Remove(a, "failed");
  EXPECT_TRUE(changed()) << "remove";
  registry_.Remove(a, "again");
  EXPECT_FALSE(changed()) << "remove of a removed id";
  clock_.Advance(kTimeoutMs + 1);
  EXPECT_THAT(registry_.ExpireStale(), ElementsAre(b));
  EXPECT_TRUE(changed()) << "expiry";
}

TEST_F(WorkerRegistryTest, ChangeListenerRunsAfterEveryChangeAndSeesIt) {
  struct Seen {
    int64_t generation;
    std::vector<std::string> ids;
  };
  std::vector<Seen> seen;
  // The listener calls back into the registry: it must run outside the lock.
  registry_.SetChangeListener([&] {
    seen.push_back({registry_.generation(), Ids(registry_.Available())});
  });

  const std::string a = Join("10.0.0.1:7000", 1, "a");
  ASSERT_EQ(seen.size(), 1u);
  EXPECT_EQ(seen.back().generation, registry_.generation());
  EXPECT_THAT(seen.back().ids, ElementsAre(a));

  const std::string b = Join("10.0.0.2:7000", 1, "b");
  ASSERT_EQ(seen.size(), 2u);
  EXPECT_THAT(seen.back().ids, UnorderedElementsAre(a, b));

  ASSERT_TRUE(registry_.Touch(a).ok());
  registry_.Remove("w-99", "unknown");
  EXPECT_EQ(seen.size(), 2u) << "no change, no call";

  registry_.Remove(a, "failed");
  ASSERT_EQ(seen.size(), 3u);
  EXPECT_THAT(seen.back().ids, ElementsAre(b));

  registry_.Quarantine(b, "x");
  ASSERT_EQ(seen.size(), 4u);
  EXPECT_THAT(seen.back().ids, IsEmpty());

  clock_.Advance(kTimeoutMs + 1);
  ASSERT_THAT(registry_.ExpireStale(), ElementsAre(b));
  ASSERT_EQ(seen.size(), 5u);
  EXPECT_EQ(seen.back().generation, registry_.generation());

  EXPECT_THAT(registry_.ExpireStale(), IsEmpty());
  EXPECT_EQ(seen.size(), 5u);
}

TEST_F(WorkerRegistryTest, ReplacedListenerIsNoLongerCalled) {
  int first = 0, second = 0;
  registry_.SetChangeListener([&] { ++first; });
  Join("10.0.0.1:7000", 1, "a");
  registry_.SetChangeListener([&] { ++second; });
  Join("10.0.0.2:7000", 1, "b");

  EXPECT_EQ(first, 1);
  EXPECT_EQ(second, 1);
}

// --- RegistrySlots (worker_slots.h): the registry's workers as attempt slots.

EnvironmentInfo Offer(const std::string& name) {
  EnvironmentInfo e;
  e.name = name;
  e.version = "1";
  e.fingerprint = "fp-" + name;
  return e;
}

class RegistrySlotsTest : public WorkerRegistryTest {
 protected:
  std::string JoinOffering(const std::string& address, const std::string& name,
                           std::vector<EnvironmentInfo> offers) {
    const std::string host = address.substr(0, address.rfind(':'));
    return registry_.Add(WorkerHello{name, 1, "0.1.0", std::move(offers)}, address,
                         name + "@" + host, std::make_shared<FakeChannel>());
  }
  std::string ReserveId(const std::set<std::string>& avoid = {},
                        const EnvironmentInfo* environment = nullptr) {
    std::optional<WorkerEntry> w = slots_.Reserve(avoid, environment);
    return w.has_value() ? w->id : "none";
  }

  RegistrySlots slots_{&registry_, /*max_in_flight_per_worker=*/2};
};

TEST_F(RegistrySlotsTest, ReservesTheLeastLoadedInRegistryOrderUpToTheLimit) {
  const std::string a = Join("10.0.0.1:1", 1, "a");
  const std::string b = Join("10.0.0.2:1", 1, "b");
  const std::string c = Join("10.0.0.3:1", 1, "c");
  // Idle ones first, in the registry's order; then the second slot of each.
  EXPECT_EQ(ReserveId(), a);
  EXPECT_EQ(ReserveId(), b);
  EXPECT_EQ(ReserveId(), c);
  EXPECT_EQ(ReserveId(), a);
  EXPECT_EQ(ReserveId({b}), c);  // b avoided: c has a free slot too
  EXPECT_EQ(ReserveId(), b);
  EXPECT_EQ(ReserveId(), "none");  // every worker at its limit
  slots_.Release(b);
  slots_.Release(b);
  EXPECT_EQ(ReserveId(), b);  // b is idle again: before a and c, which hold 2
  slots_.Release(c);
  EXPECT_EQ(ReserveId({b}), c);
  slots_.Release("w-unknown");  // a no-op
  EXPECT_EQ(ReserveId({a, c}), b);
  EXPECT_EQ(ReserveId(), "none");
}

TEST_F(RegistrySlotsTest, FollowsTheRegistryAndKeepsTheLoadOfWorkersAcrossItsChanges) {
  const std::string a = Join("10.0.0.1:1", 1, "a");
  EXPECT_EQ(ReserveId(), a);
  const std::shared_ptr<const std::vector<WorkerEntry>> before = slots_.Eligible(nullptr);
  EXPECT_EQ(Ids(*before), std::vector<std::string>{a});
  EXPECT_EQ(slots_.Eligible(nullptr), before);  // no change: the same list, not a copy
  const std::string b = Join("10.0.0.2:1", 1, "b");
  EXPECT_EQ(Ids(*slots_.Eligible(nullptr)), (std::vector<std::string>{a, b}));
  EXPECT_EQ(ReserveId(), b);  // a's attempt still counts after the change
  EXPECT_EQ(ReserveId(), a);
  EXPECT_EQ(ReserveId(), b);
  EXPECT_EQ(ReserveId(), "none");
  // A quarantined worker gets nothing; its slots come back when it does.
  registry_.Quarantine(a, "test");
  EXPECT_EQ(Ids(*slots_.Eligible(nullptr)), std::vector<std::string>{b});
  slots_.Release(b);
  EXPECT_EQ(ReserveId(), b);
  EXPECT_EQ(ReserveId(), "none");
  // The quarantine ends by the clock alone (before any sweep): a is back,
  // with the two attempts it still holds.
  clock_.Advance(kQuarantineMs);
  EXPECT_EQ(Ids(*slots_.Eligible(nullptr)), (std::vector<std::string>{a, b}));
  EXPECT_EQ(ReserveId(), "none");
  slots_.Release(a);
  EXPECT_EQ(ReserveId(), a);
}

TEST_F(RegistrySlotsTest, OnlyWorkersOfferingTheEnvironmentAreEligible) {
  const EnvironmentInfo lq = Offer("lq"), car = Offer("mountain-car");
  const std::string a = JoinOffering("10.0.0.1:1", "a", {lq});
  const std::string b = JoinOffering("10.0.0.2:1", "b", {lq, car});
  const std::string c = JoinOffering("10.0.0.3:1", "c", {car});
  EXPECT_EQ(Ids(*slots_.Eligible(&lq)), (std::vector<std::string>{a, b}));
  EXPECT_EQ(Ids(*slots_.Eligible(&car)), (std::vector<std::string>{b, c}));
  EXPECT_EQ(Ids(*slots_.Eligible(nullptr)), (std::vector<std::string>{a, b, c}));
  EnvironmentInfo other_build = car;
  other_build.fingerprint = "fp-other";
  EXPECT_TRUE(slots_.Eligible(&other_build)->empty());
  EXPECT_EQ(ReserveId({}, &car), b);
  EXPECT_EQ(ReserveId({}, &car), c);
  EXPECT_EQ(ReserveId({}, &lq), a);  // b holds one already
  EXPECT_EQ(ReserveId({a}, &lq), b);
  EXPECT_EQ(ReserveId({}, &lq), a);
  EXPECT_EQ(ReserveId({}, &lq), "none");
  EXPECT_EQ(ReserveId({}, &car), c);
  EXPECT_EQ(ReserveId({}, &other_build), "none");
}

}  // namespace
}  // namespace rpgpe
