// Workers that lie about what they are (issue 27), end to end on the real
// binaries (loopback, ephemeral ports), one test per finding; each ends with
// the honest jobs' histories equal bit for bit to `rpgpe local`'s:
//   * a poisoned descriptor (lq's real fingerprint, default horizon 2 and
//     discount 0.5) is another build: it rewrites no job, and beside one
//     honest worker the job is refused until an operator evicts it;
//   * a fake fingerprint blocks nothing: two honest identities outvote it,
//     and beside one honest worker --env-fingerprint pins the real build;
//   * a liar renaming itself is a new identity on probation each time: its
//     answers are verified until it is caught, under --verify-fraction 0.3.
// (One liar beside one honest worker, and absurd returns, are in
// reliability_test.cc; the build rule itself in environment_catalog_test.cc.)
#include <gmock/gmock.h>
#include <grpcpp/grpcpp.h>
#include <gtest/gtest.h>

#include <chrono>
#include <nlohmann/json.hpp>
#include <set>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

#include "absl/strings/str_cat.h"
#include "rpgpe/v1/rpgpe.grpc.pb.h"
#include "tests/support/history.h"
#include "tests/support/process.h"
#include "tests/support/rpc.h"

namespace rpgpe {
namespace {

using ::rpgpe::testing::BinDir;
using ::rpgpe::testing::Call;
using ::rpgpe::testing::Cluster;
using ::rpgpe::testing::CommandResult;
using ::rpgpe::testing::Connect;
using ::rpgpe::testing::ExpectHistoryEqualsTrace;
using ::rpgpe::testing::History;
using ::rpgpe::testing::IsFinal;
using ::rpgpe::testing::LocalTrace;
using ::rpgpe::testing::MakeTempDir;
using ::rpgpe::testing::ReadFile;
using ::rpgpe::testing::RunCommand;
using ::rpgpe::testing::Submit;
using ::rpgpe::testing::WaitForState;
using ::rpgpe::testing::Workers;
using ::testing::HasSubstr;

constexpr int kJobTimeoutMs = 120000;

std::vector<std::string> LqFlags(int iterations, int seed) {
  return {"--env",           "lq",
          "--samples",       "10",
          "--iterations",    std::to_string(iterations),
          "--seed",          std::to_string(seed),
          "--test-episodes", "5"};
}

class UntrustedWorkers : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = MakeTempDir("rpgpe-untrusted");
    cluster_ = std::make_unique<Cluster>(dir_, coordinator_flags_);
    ASSERT_FALSE(cluster_->StartCoordinator().empty());
    stub_ = Connect(cluster_->address());
  }

  // Starts an rpgpe-faulty-worker with `flags`; its name.
  std::string StartLiar(const std::vector<std::string>& flags) {
    std::vector<std::string> all = {"--fault-log", dir_ + "/faults.log"};
    all.insert(all.end(), flags.begin(), flags.end());
    const int index = cluster_->StartWorker(1, all, "rpgpe-faulty-worker");
    return "test-worker-" + std::to_string(index);
  }
  std::string StartHonest() { return "test-worker-" + std::to_string(cluster_->StartWorker(1)); }

  CommandResult Cli(std::vector<std::string> args) const {
    std::vector<std::string> argv = {BinDir() + "/rpgpe"};
    argv.insert(argv.end(), args.begin(), args.end());
    argv.insert(argv.end(), {"--coordinator", cluster_->address()});
    return RunCommand(argv);
  }

  // The live worker named `name`, waiting up to 20 s for it (it may be
  // dialling again); a test failure and {} when none comes.
  v1::WorkerInfo WorkerNamed(const std::string& name) const {
    for (int i = 0; i < 400; ++i) {
      for (const v1::WorkerInfo& w : Workers(stub_.get())) {
        if (w.name() == name) return w;
      }
      std::this_thread::sleep_for(std::chrono::milliseconds(50));
    }
    ADD_FAILURE() << "no worker named " << name;
    return {};
  }

  // The offers of lq, and the fingerprint of the build `worker` offers.
  std::vector<v1::EnvironmentOffer> LqOffers() const {
    v1::ListEnvironmentsResponse response;
    EXPECT_TRUE(Call(stub_.get(), &v1::Coordinator::Stub::ListEnvironments,
                     v1::ListEnvironmentsRequest(), &response)
                    .ok());
    std::vector<v1::EnvironmentOffer> lq;
    for (const v1::EnvironmentOffer& o : response.offers()) {
      if (o.environment().name() == "lq") lq.push_back(o);
    }
    return lq;
  }
  std::string FingerprintOffered(const std::string& worker) const {
    for (const v1::EnvironmentOffer& o : LqOffers()) {
      for (const std::string& name : o.worker_names()) {
        if (name == worker) return o.environment().fingerprint();
      }
    }
    ADD_FAILURE() << worker << " offers no lq";
    return "";
  }

  // The job SUCCEEDS with the history of `rpgpe local` for the same flags.
  void ExpectJobEqualsLocal(const std::vector<std::string>& flags, const std::string& tag,
                            const std::vector<std::string>& submit_only = {}) {
    const std::vector<nlohmann::json> trace = LocalTrace(flags, cluster_->dir(), tag);
    std::vector<std::string> submit = flags;
    submit.insert(submit.end(), submit_only.begin(), submit_only.end());
    const std::string id = Submit(cluster_->address(), submit);
    ASSERT_FALSE(id.empty());
    const v1::Job job = WaitForState(stub_.get(), id, IsFinal, kJobTimeoutMs);
    ASSERT_EQ(job.state(), v1::JOB_STATE_SUCCEEDED) << tag << ": " << job.error();
    ExpectHistoryEqualsTrace(History(stub_.get(), id), trace);
  }

  CommandResult SubmitRefused(const std::vector<std::string>& flags) const {
    std::vector<std::string> args = {"submit"};
    args.insert(args.end(), flags.begin(), flags.end());
    CommandResult r = Cli(args);
    EXPECT_NE(r.exit_code, 0) << r.out;
    return r;
  }

  int Faults() const {
    std::istringstream log(ReadFile(dir_ + "/faults.log"));
    int n = 0;
    for (std::string line; std::getline(log, line);) n += line.rfind("FAULT ", 0) == 0;
    return n;
  }

  std::vector<std::string> coordinator_flags_;
  std::string dir_;
  std::unique_ptr<Cluster> cluster_;
  std::unique_ptr<v1::Coordinator::Stub> stub_;
};

TEST_F(UntrustedWorkers, APoisonedDescriptorIsAnotherBuildAndRewritesNoJob) {
  // The poisoner joins first (its descriptor used to be the one kept).
  const std::string poisoner = StartLiar({"--fault", "honest", "--poison-env", "lq"});
  ASSERT_TRUE(cluster_->WaitForWorkers(1, 20000));
  StartHonest();
  StartHonest();
  ASSERT_TRUE(cluster_->WaitForWorkers(3, 20000));
  // Two builds of lq with one fingerprint: the descriptors' digests differ.
  const std::vector<v1::EnvironmentOffer> offers = LqOffers();
  ASSERT_EQ(offers.size(), 2u);
  EXPECT_EQ(offers[0].environment().fingerprint(), offers[1].environment().fingerprint());
  EXPECT_NE(offers[0].environment().digest(), offers[1].environment().digest());
  ExpectJobEqualsLocal(LqFlags(6, 21), "poisoned");
  EXPECT_EQ(WorkerNamed(poisoner).chunks_done(), 0) << "it runs no chunk of the honest build";
}

TEST_F(UntrustedWorkers, APoisonerBesideOneHonestWorkerIsRefusedUntilAnOperatorEvictsIt) {
  const std::string poisoner = StartLiar({"--fault", "honest", "--poison-env", "lq"});
  StartHonest();
  ASSERT_TRUE(cluster_->WaitForWorkers(2, 20000));
  // One identity against one: nothing tells them apart, so nothing silently
  // changes; the refusal names both builds and what to do.
  const CommandResult refused = SubmitRefused(LqFlags(4, 22));
  EXPECT_THAT(refused.err, HasSubstr("cannot choose between"));
  EXPECT_THAT(refused.err, HasSubstr("descriptor d1:"));
  EXPECT_THAT(refused.err, HasSubstr("rpgpe workers --evict"));
  const std::string id = WorkerNamed(poisoner).worker_id();
  const CommandResult evicted = Cli({"workers", "--evict", id, "--reason", "poisoned lq"});
  ASSERT_EQ(evicted.exit_code, 0) << evicted.err;
  EXPECT_THAT(evicted.out, HasSubstr("evicted " + id));
  ExpectJobEqualsLocal(LqFlags(4, 22), "evicted");
  // It dialled again under the same identity: listed, quarantined, no chunk.
  const v1::WorkerInfo back = WorkerNamed(poisoner);
  EXPECT_TRUE(back.quarantined()) << back.DebugString();
  EXPECT_THAT(back.quarantine_reason(), HasSubstr("by an operator: poisoned lq"));
  EXPECT_EQ(back.chunks_done(), 0);
}

TEST_F(UntrustedWorkers, AFakeFingerprintBlocksNothingAndAPinRunsTheRealBuild) {
  const std::string faker = StartLiar({"--fault", "honest", "--fake-fingerprint", "lq"});
  const std::string honest = StartHonest();
  ASSERT_TRUE(cluster_->WaitForWorkers(2, 20000));
  EXPECT_THAT(SubmitRefused(LqFlags(4, 23)).err, HasSubstr("cannot choose between"));
  const std::string real = FingerprintOffered(honest);
  ASSERT_NE(real, FingerprintOffered(faker));
  ExpectJobEqualsLocal(LqFlags(4, 23), "pinned", {"--env-fingerprint", real});
  // A pin nobody offers is refused naming the field.
  EXPECT_THAT(SubmitRefused({"--env", "lq", "--env-fingerprint", "p1:1111111111111111"}).err,
              HasSubstr("env.fingerprint: no live worker offers 'lq' with fingerprint"));
  // A second honest identity outvotes the faker, with or without the version.
  StartHonest();
  ASSERT_TRUE(cluster_->WaitForWorkers(3, 20000));
  ExpectJobEqualsLocal(LqFlags(4, 24), "outvoted");
  ExpectJobEqualsLocal(LqFlags(4, 25), "outvoted-version", {"--env-version", "1"});
  EXPECT_EQ(WorkerNamed(faker).chunks_done(), 0);
}

class RenamingLiar : public UntrustedWorkers {
 protected:
  RenamingLiar() { coordinator_flags_ = {"--verify-fraction", "0.3", "--quarantine-after", "1"}; }
};

TEST_F(RenamingLiar, IsOnProbationUnderEveryNameAndPoisonsNoRecord) {
  StartHonest();
  StartHonest();
  const std::string liar = StartLiar({"--fault", "zeros", "--rename-every-ms", "1500"});
  ASSERT_TRUE(cluster_->WaitForWorkers(3, 20000));
  ExpectJobEqualsLocal(LqFlags(15, 26), "renamer");
  EXPECT_GE(Faults(), 1);
  // Caught at least once, under one of its names; the honest workers never.
  std::vector<v1::QuarantineInfo> quarantined;
  const std::vector<v1::WorkerInfo> workers = Workers(stub_.get(), &quarantined);
  ASSERT_FALSE(quarantined.empty());
  for (const v1::QuarantineInfo& q : quarantined) {
    EXPECT_THAT(q.identity(), HasSubstr(liar)) << q.reason();
  }
  for (const v1::WorkerInfo& w : workers) {
    if (w.name().rfind(liar, 0) != 0) {
      EXPECT_FALSE(w.quarantined()) << w.DebugString();
    }
  }
}

}  // namespace
}  // namespace rpgpe
