// The job store's file under a running coordinator (issue 28, docs/
// reliability.md section 1), end to end on the real binaries (loopback,
// ephemeral ports):
//   * deleted: the coordinator stops acknowledging, steps down and its
//     health service says NOT_SERVING; a damaged file is refused at start
//     with the way out;
//   * full disk (a tmpfs the test mounts): commits and the job pause with
//     the reason in its status, health rpgpe.v1.JobStore is NOT_SERVING
//     while the coordinator as a whole serves reads, and once space returns
//     the job goes on and its history equals `rpgpe local`'s, bit for bit.
#include <gmock/gmock.h>
#include <gtest/gtest.h>
#include <signal.h>
#include <sys/mount.h>
#include <unistd.h>

#include <cerrno>
#include <chrono>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <string>
#include <thread>
#include <vector>

#include "rpgpe/v1/rpgpe.grpc.pb.h"
#include "tests/support/history.h"
#include "tests/support/process.h"
#include "tests/support/rpc.h"

namespace rpgpe {
namespace {

using ::rpgpe::testing::BinDir;
using ::rpgpe::testing::Cluster;
using ::rpgpe::testing::CommandResult;
using ::rpgpe::testing::Connect;
using ::rpgpe::testing::ExpectHistoryEqualsTrace;
using ::rpgpe::testing::HealthStatus;
using ::rpgpe::testing::History;
using ::rpgpe::testing::IsFinal;
using ::rpgpe::testing::LocalTrace;
using ::rpgpe::testing::MakeTempDir;
using ::rpgpe::testing::MountainCarFlags;
using ::rpgpe::testing::RunCommand;
using ::rpgpe::testing::Submit;
using ::rpgpe::testing::WaitForState;
using ::testing::HasSubstr;
using ::testing::Not;

constexpr int kStoreJobTimeoutMs = 120000;
constexpr int kServing = 1, kNotServing = 2;  // grpc.health.v1 ServingStatus

CommandResult SubmitCli(const std::string& address, const std::vector<std::string>& job_flags) {
  std::vector<std::string> argv = {BinDir() + "/rpgpe", "submit", "--coordinator", address};
  argv.insert(argv.end(), job_flags.begin(), job_flags.end());
  return RunCommand(argv);
}

// Polls until `done` holds (false after timeout_ms).
template <typename Done>
bool Eventually(Done done, int timeout_ms) {
  const auto end = std::chrono::steady_clock::now() + std::chrono::milliseconds(timeout_ms);
  while (std::chrono::steady_clock::now() < end) {
    if (done()) return true;
    std::this_thread::sleep_for(std::chrono::milliseconds(50));
  }
  return done();
}

TEST(StoreFile, DeletedUnderTheCoordinatorItStopsAcknowledgingAndADamagedOneIsRefused) {
  // Issue 28: new jobs were acknowledged into a deleted file and gone after
  // a restart; a damaged file started a coordinator whose every read failed.
  const std::string dir = MakeTempDir("rpgpe-store-file");
  const std::vector<std::string> flags = MountainCarFlags(200, 23);
  const std::vector<nlohmann::json> trace = LocalTrace(flags, dir, "ref");
  Cluster cluster(dir);
  ASSERT_FALSE(cluster.StartCoordinator().empty());
  cluster.StartWorker(1);
  ASSERT_TRUE(cluster.WaitForWorkers(1, 20000));
  auto stub = Connect(cluster.address());
  const std::string id = Submit(cluster.address(), flags);
  ASSERT_EQ(WaitForState(stub.get(), id, IsFinal, kStoreJobTimeoutMs).state(),
            v1::JOB_STATE_SUCCEEDED);
  ExpectHistoryEqualsTrace(History(stub.get(), id), trace);
  // A copy of the store (checkpointed by a graceful stop) to damage below.
  cluster.KillCoordinator(SIGTERM);
  const std::string damaged = dir + "/damaged.db";
  std::filesystem::copy_file(cluster.db(), damaged);
  ASSERT_FALSE(cluster.StartCoordinator().empty());
  ASSERT_TRUE(cluster.WaitForWorkers(1, 20000));

  ASSERT_EQ(unlink(cluster.db().c_str()), 0);
  // Noticed on the committer's timer (500 ms) or by the submit's own write.
  CommandResult refused;
  for (int i = 0; i < 100; ++i) {
    refused = SubmitCli(cluster.address(), flags);
    if (refused.exit_code != 0) break;
    std::this_thread::sleep_for(std::chrono::milliseconds(100));
  }
  EXPECT_NE(refused.exit_code, 0) << "a job acknowledged into a deleted file is lost";
  EXPECT_THAT(refused.err, HasSubstr("was deleted under the running coordinator"));
  EXPECT_THAT(cluster.coordinator_log(), HasSubstr("was deleted under the running coordinator"));
  // Stepped down: not serving, as a whole and its job store.
  EXPECT_TRUE(Eventually([&] { return HealthStatus(cluster.address()) == kNotServing; }, 10000));
  EXPECT_EQ(HealthStatus(cluster.address(), "rpgpe.v1.Coordinator"), kNotServing);
  EXPECT_EQ(HealthStatus(cluster.address(), "rpgpe.v1.JobStore"), kNotServing);

  // A damaged file (8 KiB of garbage in the middle): refused at start,
  // naming the way out.
  const auto size = std::filesystem::file_size(damaged);
  ASSERT_GT(size, 32u * 1024);
  {
    std::fstream file(damaged, std::ios::binary | std::ios::in | std::ios::out);
    file.seekp(static_cast<std::streamoff>(size / 2));
    const std::string garbage(8192, '\x5a');
    file.write(garbage.data(), static_cast<std::streamsize>(garbage.size()));
  }
  const CommandResult start =
      RunCommand({BinDir() + "/rpgpe-coordinator", "--listen", "127.0.0.1:0", "--db", damaged});
  EXPECT_NE(start.exit_code, 0);
  EXPECT_THAT(start.out + start.err, HasSubstr("fails its integrity check"));
  EXPECT_THAT(start.out + start.err, HasSubstr(".recover"));
}

// A tmpfs of `megabytes` mounted on a new directory for the test's
// lifetime (lazily unmounted at the end, after the processes using it).
class TmpfsMount {
 public:
  TmpfsMount(const std::string& dir, int megabytes) : dir_(dir) {
    const std::string options = "size=" + std::to_string(megabytes) + "m";
    mounted_ = ::mount("tmpfs", dir.c_str(), "tmpfs", MS_NOSUID | MS_NODEV, options.c_str()) == 0;
    if (!mounted_) error_ = std::strerror(errno);
  }
  ~TmpfsMount() {
    if (mounted_) ::umount2(dir_.c_str(), MNT_DETACH);
  }
  bool mounted() const { return mounted_; }
  const std::string& error() const { return error_; }

 private:
  const std::string dir_;
  bool mounted_ = false;
  std::string error_;
};

// Writes `path` until the file system is full; returns the bytes written.
int64_t FillDisk(const std::string& path) {
  std::FILE* f = std::fopen(path.c_str(), "wb");
  if (f == nullptr) return 0;
  std::setvbuf(f, nullptr, _IONBF, 0);
  const std::string block(64 * 1024, 'x');
  int64_t written = 0;
  while (true) {
    const size_t n = std::fwrite(block.data(), 1, block.size(), f);
    written += static_cast<int64_t>(n);
    if (n < block.size()) break;
  }
  std::fclose(f);
  return written;
}

TEST(StoreFile, AFullDiskPausesTheJobAndItGoesOnWhenSpaceReturns) {
  // Issue 28: a full disk failed the running job for good. It pauses now,
  // says why, and goes on; nothing fails.
  if (::geteuid() != 0) GTEST_SKIP() << "needs root to mount a tmpfs: running as uid " << geteuid();
  const std::string dir = MakeTempDir("rpgpe-full-disk");
  const std::string disk = dir + "/disk";
  std::filesystem::create_directory(disk);
  TmpfsMount mount(disk, 16);
  ASSERT_TRUE(mount.mounted()) << "mount tmpfs on " << disk << ": " << mount.error();
  // More iterations than a job publishes ahead of the store (1,000): it
  // must stop and wait for the store.
  const std::vector<std::string> flags = MountainCarFlags(2500, 29);
  const std::vector<nlohmann::json> trace = LocalTrace(flags, dir, "ref");
  Cluster cluster(disk);
  ASSERT_FALSE(cluster.StartCoordinator().empty()) << cluster.coordinator_log();
  cluster.StartWorker(1);
  ASSERT_TRUE(cluster.WaitForWorkers(1, 20000));
  auto stub = Connect(cluster.address());
  EXPECT_EQ(HealthStatus(cluster.address(), "rpgpe.v1.JobStore"), kServing);
  const std::string id = Submit(cluster.address(), flags);
  ASSERT_FALSE(id.empty());
  WaitForState(
      stub.get(), id, [](const v1::Job& job) { return job.iteration() >= 5 || IsFinal(job); },
      kStoreJobTimeoutMs);
  ASSERT_GT(FillDisk(disk + "/filler"), 0);

  // Paused: the reason in its status, not failed; the store's health says
  // so while the coordinator serves reads.
  const v1::Job paused = WaitForState(
      stub.get(), id,
      [](const v1::Job& job) {
        return IsFinal(job) || job.reason().find("paused since") != std::string::npos;
      },
      kStoreJobTimeoutMs);
  ASSERT_EQ(paused.state(), v1::JOB_STATE_RUNNING) << paused.error();
  EXPECT_THAT(paused.reason(), HasSubstr("the job store cannot take writes"));
  EXPECT_THAT(paused.reason(), HasSubstr("disk is full"));
  EXPECT_TRUE(Eventually(
      [&] { return HealthStatus(cluster.address(), "rpgpe.v1.JobStore") == kNotServing; }, 10000));
  EXPECT_EQ(HealthStatus(cluster.address()), kServing);
  EXPECT_THAT(cluster.coordinator_log(), HasSubstr("job store cannot take writes"));
  // It stops ahead of the store instead of running away from it: at most
  // 1,000 iterations past its last commit, then it holds still.
  int64_t last = -1;
  bool held = false;
  for (int i = 0; i < 60 && !held; ++i) {
    const v1::Job now = WaitForState(
        stub.get(), id, [](const v1::Job&) { return true; }, 10000);
    ASSERT_FALSE(IsFinal(now)) << now.error();
    held = now.iteration() == last && now.iteration() >= 1000;
    last = now.iteration();
    if (!held) std::this_thread::sleep_for(std::chrono::seconds(1));
  }
  EXPECT_TRUE(held) << "still running at iteration " << last << " with its store full";
  EXPECT_LT(last, 2500);
  // A submit meanwhile is durable or refused in the coordinator's own words
  // (never "cannot reach coordinator").
  const CommandResult extra = SubmitCli(cluster.address(), MountainCarFlags(3, 30));
  if (extra.exit_code != 0) {
    EXPECT_THAT(extra.err, HasSubstr("the coordinator cannot serve this now"));
    EXPECT_THAT(extra.err, Not(HasSubstr("cannot reach coordinator")));
  }

  // Space returns: the job goes on, as if nothing happened.
  ASSERT_EQ(std::remove((disk + "/filler").c_str()), 0);
  const v1::Job done = WaitForState(stub.get(), id, IsFinal, kStoreJobTimeoutMs);
  ASSERT_EQ(done.state(), v1::JOB_STATE_SUCCEEDED) << done.error();
  EXPECT_EQ(done.reason(), "");
  ExpectHistoryEqualsTrace(History(stub.get(), id), trace);
  EXPECT_EQ(HealthStatus(cluster.address(), "rpgpe.v1.JobStore"), kServing);
  EXPECT_THAT(cluster.coordinator_log(), HasSubstr("job store writable again"));
  EXPECT_THAT(cluster.coordinator_log(), Not(HasSubstr("failed")));
}

}  // namespace
}  // namespace rpgpe
