// What keeps a coordinator alive and alone: the memory estimate and limits
// a job must fit (server/job_limits.h), the machine's limits the defaults
// come from (daemon/machine.h, read from a fake /proc and /sys tree), and the
// lock that keeps a second coordinator off a job store (server/store_lock.h).
#include <gmock/gmock.h>
#include <gtest/gtest.h>
#include <sys/wait.h>
#include <unistd.h>

#include <filesystem>
#include <fstream>
#include <string>

#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "common/estimator.h"
#include "common/job_spec.h"
#include "daemon/machine.h"
#include "server/job_limits.h"
#include "server/store_lock.h"

namespace rpgpe {
namespace {

using ::testing::HasSubstr;

constexpr int64_t kMiB = int64_t{1} << 20;

// A synthetic-environment job with an MLP of the given hidden widths: d is
// 4 inputs x widths x 1 output, with biases.
JobSpec SyntheticJob(int samples, std::vector<int> hidden) {
  JobRequest request;
  request.env.name = "synthetic";
  request.policy.kind = "mlp";
  request.policy.hidden = std::move(hidden);
  request.samples = samples;
  request.iterations = 1;
  absl::StatusOr<JobSpec> spec = ResolveJobSpec(request);
  EXPECT_TRUE(spec.ok()) << spec.status();
  return *spec;
}

int64_t Dim(const JobSpec& spec) {
  absl::StatusOr<int> d = ParameterDimension(spec.problem);
  EXPECT_TRUE(d.ok()) << d.status();
  return *d;
}

// The engine holds no N x d matrix: the estimate is O(N + d), the
// estimator's per-sample partial sums (N per group of chunks, at most 64
// groups) and d-sized vectors.
TEST(JobLimits, TheEstimateHasNoNByDMatrix) {
  const JobSpec spec = SyntheticJob(1000, {1000});
  const int64_t d = Dim(spec);
  ASSERT_EQ(d, 4 * 1000 + 1000 + 1000 * 1 + 1);
  const int64_t groups = std::min<int64_t>((d + kEstimatorChunk - 1) / kEstimatorChunk, 64);
  const int64_t bytes = EstimateJobMemory(spec, d);
  // 60 d-vectors, and 8 more for the best test's distribution (the job runs
  // test episodes).
  ASSERT_GT(spec.test_episodes, 0);
  EXPECT_GE(bytes, 8 * 1000 * groups + 8 * 68 * d);
  EXPECT_LE(bytes, 8 * 1000 * groups + 8 * 68 * d + 64 * ChunkMessageBytes(spec, d) + 2 * kMiB);
  JobSpec untested = spec;
  untested.test_episodes = 0;
  EXPECT_EQ(bytes - EstimateJobMemory(untested, d), 8 * 8 * d);
  // Far below the N x d matrix it no longer holds (at N = 1e4: 480 MB).
  EXPECT_LT(EstimateJobMemory(SyntheticJob(10000, {1000}), d), 8 * 10000 * d / 20);
  // Linear in N for fixed d (beyond the in-flight messages' cap of 64): the
  // partial sums and the returns.
  const int64_t twice = EstimateJobMemory(SyntheticJob(2000, {1000}), d);
  EXPECT_EQ(twice - bytes, 8 * 1000 * groups + 64 * 1000);
}

TEST(JobLimits, TheStepRulesStateIsCounted) {
  JobSpec spec = SyntheticJob(10, {1000});
  const int64_t d = Dim(spec);
  const int64_t normalized = EstimateJobMemory(spec, d);
  spec.step.kind = StepKind::kClipUp;  // the velocity (d), in the trainer and its checkpoint
  EXPECT_EQ(EstimateJobMemory(spec, d) - normalized, 8 * 2 * d);
  spec.step.kind = StepKind::kAdam;  // m and v (2d each), twice
  EXPECT_EQ(EstimateJobMemory(spec, d) - normalized, 8 * 8 * d);
  spec.step.kind = StepKind::kConstant;
  EXPECT_EQ(EstimateJobMemory(spec, d), normalized);
}

TEST(JobLimits, AChunkMessageCarriesEtaAndTau) {
  const JobSpec spec = SyntheticJob(10, {1000});
  const int64_t d = Dim(spec);
  EXPECT_GE(ChunkMessageBytes(spec, d), 16 * d);
}

TEST(JobLimits, AJobOverTheOneJobLimitIsRejectedNamingSamplesDAndTheFlag) {
  // 100000 samples x 24 chunks of partial sums (18 MiB), 60 x 6001 doubles
  // and 64 chunk messages: about 27 MiB.
  const JobSpec spec = SyntheticJob(100000, {1000});
  const int64_t d = Dim(spec);
  JobLimits limits{.max_job_bytes = 16 * kMiB, .max_total_bytes = 0};
  const absl::Status s = CheckJobLimits(spec, d, limits);
  EXPECT_EQ(s.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(s.message(), HasSubstr("samples: N = 100000 with d = 6001"));
  EXPECT_THAT(s.message(), HasSubstr("--max-job-memory"));
  EXPECT_THAT(s.message(), HasSubstr("16.0 MiB"));
}

TEST(JobLimits, AJobOverTheTotalLimitIsRejectedNamingThatFlag) {
  const JobSpec spec = SyntheticJob(100000, {1000});
  JobLimits limits{.max_job_bytes = 0, .max_total_bytes = 16 * kMiB};
  const absl::Status s = CheckJobLimits(spec, Dim(spec), limits);
  EXPECT_EQ(s.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(s.message(), HasSubstr("--max-total-memory"));
}

TEST(JobLimits, AChunkMessageOverTheMessageLimitIsRejectedNamingD) {
  // d = 4 x 300 + 300 + 300 x 300 + 300 + 300 + 1 = 92101: 1.4 MiB of eta and tau.
  const JobSpec spec = SyntheticJob(10, {300, 300});
  const int64_t d = Dim(spec);
  JobLimits limits{.max_job_bytes = 0, .max_total_bytes = 0, .max_message_bytes = 1 * kMiB};
  const absl::Status s = CheckJobLimits(spec, d, limits);
  EXPECT_EQ(s.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(s.message(), HasSubstr(absl::StrCat("policy: d = ", d)));
  EXPECT_THAT(s.message(), HasSubstr("--max-message-mb"));
  limits.max_message_bytes = 64 * kMiB;
  EXPECT_TRUE(CheckJobLimits(spec, d, limits).ok());
}

TEST(JobLimits, TheLargestValidSpecIsSizedAndRejectedOverTheLimitNotAllocated) {
  // N = 1e6 and d near 1e6 are each valid; together the engine needs about
  // 2 GB (64 N partial sums, 60 d-vectors, 64 chunk messages of 18 MB): a
  // 16 GiB machine (12 GiB for jobs) takes it, a 2 GiB one must refuse it.
  const JobSpec spec = SyntheticJob(kMaxSamples, {1000, 996});
  const int64_t d = Dim(spec);
  ASSERT_GT(d, 990000);
  const int64_t bytes = EstimateJobMemory(spec, d);
  EXPECT_GT(bytes, int64_t{8} * kMaxSamples * 64 + 8 * 60 * d);
  EXPECT_LT(bytes, int64_t{3} << 30);
  EXPECT_TRUE(CheckJobLimits(spec, d, DefaultJobLimits(int64_t{16} << 30, 64 * kMiB)).ok());
  EXPECT_EQ(CheckJobLimits(spec, d, DefaultJobLimits(int64_t{2} << 30, 64 * kMiB)).code(),
            absl::StatusCode::kInvalidArgument);
}

TEST(JobLimits, DefaultsAreThreeQuartersOfTheMemoryLimitForAllJobsAndForOne) {
  const JobLimits limits = DefaultJobLimits(4096 * kMiB, 64 * kMiB);
  EXPECT_EQ(limits.max_total_bytes, 3072 * kMiB);
  EXPECT_EQ(limits.max_job_bytes, 3072 * kMiB);
  EXPECT_EQ(limits.max_message_bytes, 64 * kMiB);
}

// ------------------------------------------------------------ machine limits

class FakeMachine : public ::testing::Test {
 protected:
  void SetUp() override {
    root_ = ::testing::TempDir() + "/rpgpe-machine-" + std::to_string(getpid()) + "-" +
            ::testing::UnitTest::GetInstance()->current_test_info()->name();
    std::filesystem::remove_all(root_);
    Write("physical_memory_bytes", std::to_string(int64_t{64} << 30));
    Write("affinity_cpus", "16");
  }
  void TearDown() override { std::filesystem::remove_all(root_); }

  void Write(const std::string& relative, const std::string& text) {
    const std::filesystem::path path = root_ + "/" + relative;
    std::filesystem::create_directories(path.parent_path());
    std::ofstream(path) << text << "\n";
  }

  std::string root_;
};

TEST_F(FakeMachine, NoCgroupLimitsMeanThePhysicalMachine) {
  Write("proc/self/cgroup", "0::/user.slice");
  Write("sys/fs/cgroup/user.slice/memory.max", "max");
  Write("sys/fs/cgroup/user.slice/cpu.max", "max 100000");
  const MachineLimits m = ReadMachineLimits(root_);
  EXPECT_FALSE(m.cgroup_memory_bytes.has_value());
  EXPECT_FALSE(m.cgroup_cpus.has_value());
  EXPECT_EQ(m.memory_bytes(), int64_t{64} << 30);
  EXPECT_EQ(m.cpus(), 16);
}

TEST_F(FakeMachine, CgroupV2LimitsOfTheProcessCgroupApply) {
  Write("proc/self/cgroup", "0::/kubepods/pod1/c1");
  Write("sys/fs/cgroup/kubepods/pod1/c1/memory.max", std::to_string(512 * kMiB));
  Write("sys/fs/cgroup/kubepods/pod1/c1/cpu.max", "250000 100000");  // 2.5 CPUs
  const MachineLimits m = ReadMachineLimits(root_);
  EXPECT_EQ(m.memory_bytes(), 512 * kMiB);
  EXPECT_EQ(m.cpus(), 3);  // rounded up
}

TEST_F(FakeMachine, InsideAContainerTheCgroupIsTheMountsRoot) {
  // The cgroup namespace shows the path, but the container's mount has the
  // files at its root.
  Write("proc/self/cgroup", "0::/");
  Write("sys/fs/cgroup/memory.max", std::to_string(256 * kMiB));
  Write("sys/fs/cgroup/cpu.max", "100000 100000");
  const MachineLimits m = ReadMachineLimits(root_);
  EXPECT_EQ(m.memory_bytes(), 256 * kMiB);
  EXPECT_EQ(m.cpus(), 1);
}

TEST_F(FakeMachine, CgroupV1LimitsApplyAndItsNoLimitValueIsIgnored) {
  Write("proc/self/cgroup", "5:memory:/docker/abc\n3:cpu,cpuacct:/docker/abc");
  Write("sys/fs/cgroup/memory/docker/abc/memory.limit_in_bytes", std::to_string(1024 * kMiB));
  Write("sys/fs/cgroup/cpu,cpuacct/docker/abc/cpu.cfs_quota_us", "200000");
  Write("sys/fs/cgroup/cpu,cpuacct/docker/abc/cpu.cfs_period_us", "100000");
  MachineLimits m = ReadMachineLimits(root_);
  EXPECT_EQ(m.memory_bytes(), 1024 * kMiB);
  EXPECT_EQ(m.cpus(), 2);

  Write("sys/fs/cgroup/memory/docker/abc/memory.limit_in_bytes", "9223372036854771712");
  Write("sys/fs/cgroup/cpu,cpuacct/docker/abc/cpu.cfs_quota_us", "-1");
  m = ReadMachineLimits(root_);
  EXPECT_FALSE(m.cgroup_memory_bytes.has_value());
  EXPECT_FALSE(m.cgroup_cpus.has_value());
  EXPECT_EQ(m.cpus(), 16);
}

TEST_F(FakeMachine, AffinityBelowTheCgroupQuotaWins) {
  Write("affinity_cpus", "2");
  Write("proc/self/cgroup", "0::/");
  Write("sys/fs/cgroup/cpu.max", "800000 100000");
  EXPECT_EQ(ReadMachineLimits(root_).cpus(), 2);
}

TEST(Machine, TheRealMachineHasMemoryAndAtLeastOneCpu) {
  const MachineLimits m = ReadMachineLimits();
  EXPECT_GT(m.memory_bytes(), 64 * kMiB);
  EXPECT_GE(m.cpus(), 1);
}

// ------------------------------------------------------------ store lock

TEST(StoreLock, ASecondHolderIsRefusedNamingTheFirstAndTheLockIsFreedOnRelease) {
  const std::string db = ::testing::TempDir() + "/rpgpe-lock-" + std::to_string(getpid()) + ".db";
  absl::StatusOr<std::unique_ptr<StoreLock>> first = StoreLock::Acquire(db);
  ASSERT_TRUE(first.ok()) << first.status();
  EXPECT_EQ((*first)->path(), db + ".lock");

  // Another process (flock is per open file: a child is the honest test).
  const pid_t child = fork();
  if (child == 0) {
    absl::StatusOr<std::unique_ptr<StoreLock>> second = StoreLock::Acquire(db);
    const bool refused =
        !second.ok() && second.status().code() == absl::StatusCode::kFailedPrecondition &&
        absl::StrContains(second.status().message(), absl::StrCat("pid ", getppid())) &&
        absl::StrContains(second.status().message(), db);
    _exit(refused ? 0 : 1);
  }
  int status = 0;
  ASSERT_EQ(waitpid(child, &status, 0), child);
  EXPECT_TRUE(WIFEXITED(status) && WEXITSTATUS(status) == 0)
      << "a second process got the lock, or its message does not name the holder";

  first->reset();  // released: another process may take it
  const pid_t again = fork();
  if (again == 0) _exit(StoreLock::Acquire(db).ok() ? 0 : 1);
  ASSERT_EQ(waitpid(again, &status, 0), again);
  EXPECT_TRUE(WIFEXITED(status) && WEXITSTATUS(status) == 0);
  std::filesystem::remove(db + ".lock");
}

TEST(StoreLock, AnInMemoryStoreNeedsNoLock) {
  absl::StatusOr<std::unique_ptr<StoreLock>> a = StoreLock::Acquire(":memory:");
  absl::StatusOr<std::unique_ptr<StoreLock>> b = StoreLock::Acquire(":memory:");
  EXPECT_TRUE(a.ok());
  EXPECT_TRUE(b.ok());
}

TEST(StoreLock, AnUncreatableLockFileIsUnavailableNamingIt) {
  absl::StatusOr<std::unique_ptr<StoreLock>> lock =
      StoreLock::Acquire("/nonexistent-rpgpe-dir/jobs.db");
  EXPECT_EQ(lock.status().code(), absl::StatusCode::kUnavailable);
  EXPECT_THAT(lock.status().message(), HasSubstr("/nonexistent-rpgpe-dir/jobs.db.lock"));
}

}  // namespace
}  // namespace rpgpe
