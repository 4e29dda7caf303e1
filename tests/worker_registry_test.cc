// WorkerRegistry: registration, heartbeats, expiry at exactly the timeout,
// re-registration, the generation counter and the change listener. Time is
// a FakeClock advanced by hand, so nothing here sleeps.
#include "server/worker_registry.h"

#include <cstdint>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "gmock/gmock.h"
#include "gtest/gtest.h"
#include "server/clock.h"

namespace rpgpe {
namespace {

using ::testing::ElementsAre;
using ::testing::HasSubstr;
using ::testing::IsEmpty;
using ::testing::UnorderedElementsAre;

constexpr int64_t kTimeoutMs = 1000;

// A clock that moves only when told to.
class FakeClock : public Clock {
 public:
  int64_t NowUnixMs() override { return kUnixEpochOffsetMs + now_ms_; }
  int64_t MonotonicMs() override { return now_ms_; }
  void Advance(int64_t ms) { now_ms_ += ms; }

  static constexpr int64_t kUnixEpochOffsetMs = 1'700'000'000'000;

 private:
  int64_t now_ms_ = 5'000;  // not 0, so "unset" and "at start" differ
};

std::vector<std::string> Ids(const std::vector<WorkerEntry>& workers) {
  std::vector<std::string> ids;
  for (const WorkerEntry& w : workers) ids.push_back(w.id);
  return ids;
}

class WorkerRegistryTest : public ::testing::Test {
 protected:
  FakeClock clock_;
  WorkerRegistry registry_{&clock_, kTimeoutMs};
};

TEST_F(WorkerRegistryTest, RegisteredWorkerIsListedWithItsDetails) {
  const std::string id = registry_.Register("10.0.0.1:7000", 4, "host-a");

  EXPECT_EQ(id, "w-1");
  EXPECT_TRUE(registry_.Contains(id));
  const std::vector<WorkerEntry> workers = registry_.List();
  ASSERT_EQ(workers.size(), 1u);
  const WorkerEntry& w = workers[0];
  EXPECT_EQ(w.id, id);
  EXPECT_EQ(w.address, "10.0.0.1:7000");
  EXPECT_EQ(w.threads, 4);
  EXPECT_EQ(w.name, "host-a");
  EXPECT_EQ(w.registered_ms, 5'000);
  EXPECT_EQ(w.last_heartbeat_ms, 5'000);
  EXPECT_EQ(w.last_heartbeat_unix_ms, FakeClock::kUnixEpochOffsetMs + 5'000);
  EXPECT_EQ(w.chunks_done, 0);
  EXPECT_EQ(w.chunks_failed, 0);
  EXPECT_EQ(w.rollouts_done, 0);
}

TEST_F(WorkerRegistryTest, WorkersAtDifferentAddressesGetDistinctIds) {
  const std::string a = registry_.Register("10.0.0.1:7000", 1, "");
  const std::string b = registry_.Register("10.0.0.2:7000", 1, "");

  EXPECT_NE(a, b);
  EXPECT_THAT(Ids(registry_.List()), UnorderedElementsAre(a, b));
}

TEST_F(WorkerRegistryTest, ThreadsBelowOneCountAsOne) {
  const std::string id = registry_.Register("10.0.0.1:7000", 0, "");

  ASSERT_TRUE(registry_.Get(id).has_value());
  EXPECT_EQ(registry_.Get(id)->threads, 1);
}

TEST_F(WorkerRegistryTest, GetOfUnknownIdIsEmpty) {
  EXPECT_FALSE(registry_.Get("w-42").has_value());
  EXPECT_FALSE(registry_.Contains("w-42"));
}

TEST_F(WorkerRegistryTest, HeartbeatRecordsTheTime) {
  const std::string id = registry_.Register("10.0.0.1:7000", 1, "");
  clock_.Advance(300);

  ASSERT_TRUE(registry_.Heartbeat(id).ok());

  EXPECT_EQ(registry_.Get(id)->last_heartbeat_ms, 5'300);
  EXPECT_EQ(registry_.Get(id)->last_heartbeat_unix_ms, FakeClock::kUnixEpochOffsetMs + 5'300);
  EXPECT_EQ(registry_.Get(id)->registered_ms, 5'000);
}

TEST_F(WorkerRegistryTest, HeartbeatsKeepAWorkerAliveLongPastTheTimeout) {
  const std::string id = registry_.Register("10.0.0.1:7000", 1, "");
  for (int i = 0; i < 10; ++i) {
    clock_.Advance(kTimeoutMs - 1);
    ASSERT_TRUE(registry_.Heartbeat(id).ok());
    EXPECT_THAT(registry_.ExpireStale(), IsEmpty());
  }
  EXPECT_TRUE(registry_.Contains(id));
}

TEST_F(WorkerRegistryTest, ExpiresExactlyWhenTheLastHeartbeatIsOlderThanTheTimeout) {
  const std::string id = registry_.Register("10.0.0.1:7000", 1, "");
  clock_.Advance(400);
  ASSERT_TRUE(registry_.Heartbeat(id).ok());  // last heartbeat at 5400

  clock_.Advance(kTimeoutMs);  // age == timeout: not older yet
  EXPECT_THAT(registry_.ExpireStale(), IsEmpty());
  EXPECT_TRUE(registry_.Contains(id));

  clock_.Advance(1);  // age == timeout + 1
  EXPECT_THAT(registry_.ExpireStale(), ElementsAre(id));
  EXPECT_FALSE(registry_.Contains(id));
  EXPECT_THAT(registry_.List(), IsEmpty());
}

TEST_F(WorkerRegistryTest, ExpireStaleDropsOnlyTheStaleWorkers) {
  const std::string stale = registry_.Register("10.0.0.1:7000", 1, "");
  clock_.Advance(600);
  const std::string fresh = registry_.Register("10.0.0.2:7000", 1, "");
  clock_.Advance(kTimeoutMs - 600 + 1);  // stale: age timeout + 1; fresh: age 401

  EXPECT_THAT(registry_.ExpireStale(), ElementsAre(stale));
  EXPECT_THAT(Ids(registry_.List()), ElementsAre(fresh));
}

TEST_F(WorkerRegistryTest, HeartbeatOfUnknownIdIsNotFound) {
  EXPECT_EQ(registry_.Heartbeat("w-7").code(), absl::StatusCode::kNotFound);
}

TEST_F(WorkerRegistryTest, HeartbeatFromAnotherAddressIsNotFound) {
  // After a coordinator restart an old id may name a different worker; the
  // address in the heartbeat tells them apart.
  const std::string id = registry_.Register("10.0.0.1:7000", 1, "");
  EXPECT_TRUE(registry_.Heartbeat(id, "10.0.0.1:7000").ok());
  const absl::Status status = registry_.Heartbeat(id, "10.0.0.2:7000");
  EXPECT_EQ(status.code(), absl::StatusCode::kNotFound);
  EXPECT_THAT(std::string(status.message()), HasSubstr("10.0.0.1:7000"));
  EXPECT_TRUE(registry_.Contains(id));  // the rightful holder keeps it
}

TEST(WorkerRegistryIncarnation, RegistriesWithFreshPrefixesNeverShareIds) {
  FakeClock clock;
  const std::string prefix_a = WorkerRegistry::NewIncarnationPrefix();
  const std::string prefix_b = WorkerRegistry::NewIncarnationPrefix();
  ASSERT_NE(prefix_a, prefix_b);  // 32 random bits: a collision here is a 2^-32 event
  WorkerRegistry a(&clock, 1000, prefix_a);
  WorkerRegistry b(&clock, 1000, prefix_b);
  const std::string id = a.Register("10.0.0.1:7000", 1, "");
  EXPECT_EQ(id, prefix_a + "1");
  b.Register("10.0.0.2:7000", 1, "");
  EXPECT_FALSE(b.Contains(id));
  EXPECT_EQ(b.Heartbeat(id).code(), absl::StatusCode::kNotFound);
}

TEST_F(WorkerRegistryTest, HeartbeatOfExpiredWorkerIsNotFound) {
  const std::string id = registry_.Register("10.0.0.1:7000", 1, "");
  clock_.Advance(kTimeoutMs + 1);
  ASSERT_THAT(registry_.ExpireStale(), ElementsAre(id));

  const absl::Status status = registry_.Heartbeat(id);

  EXPECT_EQ(status.code(), absl::StatusCode::kNotFound);
  EXPECT_FALSE(registry_.Contains(id));  // the heartbeat did not revive it
}

TEST_F(WorkerRegistryTest, HeartbeatOfRemovedWorkerIsNotFound) {
  const std::string id = registry_.Register("10.0.0.1:7000", 1, "");
  registry_.Remove(id, "batch call failed");

  EXPECT_FALSE(registry_.Contains(id));
  EXPECT_EQ(registry_.Heartbeat(id).code(), absl::StatusCode::kNotFound);
}

TEST_F(WorkerRegistryTest, RemoveOfUnknownIdIsANoOp) {
  const std::string id = registry_.Register("10.0.0.1:7000", 1, "");
  const int64_t generation = registry_.generation();

  registry_.Remove("w-99", "never existed");

  EXPECT_EQ(registry_.generation(), generation);
  EXPECT_THAT(Ids(registry_.List()), ElementsAre(id));
}

TEST_F(WorkerRegistryTest, ReRegisteringAtTheSameAddressReplacesTheOldEntry) {
  const std::string old_id = registry_.Register("10.0.0.1:7000", 1, "before");
  const std::string other = registry_.Register("10.0.0.2:7000", 1, "");
  registry_.RecordChunk(old_id, true, 5);
  clock_.Advance(250);

  const std::string new_id = registry_.Register("10.0.0.1:7000", 8, "after");

  EXPECT_NE(new_id, old_id);
  EXPECT_FALSE(registry_.Contains(old_id));
  EXPECT_EQ(registry_.Heartbeat(old_id).code(), absl::StatusCode::kNotFound);
  EXPECT_THAT(Ids(registry_.List()), UnorderedElementsAre(new_id, other));
  const WorkerEntry entry = *registry_.Get(new_id);
  EXPECT_EQ(entry.address, "10.0.0.1:7000");
  EXPECT_EQ(entry.threads, 8);
  EXPECT_EQ(entry.name, "after");
  EXPECT_EQ(entry.registered_ms, 5'250);
  EXPECT_EQ(entry.chunks_done, 0);  // a fresh entry, not the old counters
  EXPECT_EQ(entry.rollouts_done, 0);
}

TEST_F(WorkerRegistryTest, RecordChunkCountsSuccessesFailuresAndRollouts) {
  const std::string id = registry_.Register("10.0.0.1:7000", 1, "");

  registry_.RecordChunk(id, true, 10);
  registry_.RecordChunk(id, true, 3);
  registry_.RecordChunk(id, false, 0);
  registry_.RecordChunk("w-99", true, 100);  // unknown: ignored

  const WorkerEntry entry = *registry_.Get(id);
  EXPECT_EQ(entry.chunks_done, 2);
  EXPECT_EQ(entry.chunks_failed, 1);
  EXPECT_EQ(entry.rollouts_done, 13);
}

TEST_F(WorkerRegistryTest, GenerationIncreasesOnEveryChangeAndOnlyThen) {
  int64_t generation = registry_.generation();
  auto changed = [&] {
    const int64_t now = registry_.generation();
    const bool increased = now > generation;
    generation = now;
    return increased;
  };

  const std::string a = registry_.Register("10.0.0.1:7000", 1, "");
  EXPECT_TRUE(changed()) << "register";
  const std::string b = registry_.Register("10.0.0.2:7000", 1, "");
  EXPECT_TRUE(changed()) << "second register";
  const std::string a2 = registry_.Register("10.0.0.1:7000", 1, "");
  EXPECT_TRUE(changed()) << "re-register";

  clock_.Advance(100);
  ASSERT_TRUE(registry_.Heartbeat(b).ok());
  EXPECT_FALSE(changed()) << "heartbeat";
  registry_.RecordChunk(b, true, 1);
  EXPECT_FALSE(changed()) << "record batch";
  EXPECT_THAT(registry_.ExpireStale(), IsEmpty());
  EXPECT_FALSE(changed()) << "expiry that drops nothing";
  registry_.Remove(a, "already replaced");
  EXPECT_FALSE(changed()) << "remove of a replaced id";

  registry_.Remove(a2, "failed");
  EXPECT_TRUE(changed()) << "remove";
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
    seen.push_back({registry_.generation(), Ids(registry_.List())});
  });

  const std::string a = registry_.Register("10.0.0.1:7000", 1, "");
  ASSERT_EQ(seen.size(), 1u);
  EXPECT_EQ(seen.back().generation, registry_.generation());
  EXPECT_THAT(seen.back().ids, ElementsAre(a));

  const std::string b = registry_.Register("10.0.0.2:7000", 1, "");
  ASSERT_EQ(seen.size(), 2u);
  EXPECT_THAT(seen.back().ids, UnorderedElementsAre(a, b));

  ASSERT_TRUE(registry_.Heartbeat(a).ok());
  registry_.Remove("w-99", "unknown");
  EXPECT_EQ(seen.size(), 2u) << "no change, no call";

  registry_.Remove(a, "failed");
  ASSERT_EQ(seen.size(), 3u);
  EXPECT_THAT(seen.back().ids, ElementsAre(b));

  clock_.Advance(kTimeoutMs + 1);
  ASSERT_THAT(registry_.ExpireStale(), ElementsAre(b));
  ASSERT_EQ(seen.size(), 4u);
  EXPECT_THAT(seen.back().ids, IsEmpty());
  EXPECT_EQ(seen.back().generation, registry_.generation());

  EXPECT_THAT(registry_.ExpireStale(), IsEmpty());
  EXPECT_EQ(seen.size(), 4u);
}

TEST_F(WorkerRegistryTest, ReplacedListenerIsNoLongerCalled) {
  int first = 0, second = 0;
  registry_.SetChangeListener([&] { ++first; });
  registry_.Register("10.0.0.1:7000", 1, "");
  registry_.SetChangeListener([&] { ++second; });
  registry_.Register("10.0.0.2:7000", 1, "");

  EXPECT_EQ(first, 1);
  EXPECT_EQ(second, 1);
}

}  // namespace
}  // namespace rpgpe
