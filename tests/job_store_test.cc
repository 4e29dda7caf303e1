// Tests of SqliteJobStore: the JobStore contract, durability across reopen
// and SIGKILL, atomicity of failed writes, concurrency, and rejection of
// files that are not rpgpe databases.
#include "server/job_store.h"

#include <signal.h>
#include <sqlite3.h>
#include <sys/types.h>
#include <sys/wait.h>
#include <unistd.h>

#include <atomic>
#include <cstdint>
#include <filesystem>
#include <fstream>
#include <memory>
#include <set>
#include <string>
#include <thread>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/strings/escaping.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/synchronization/notification.h"
#include "common/names.h"
#include "gmock/gmock.h"
#include "google/protobuf/util/message_differencer.h"
#include "gtest/gtest.h"
#include "proto/convert.h"
#include "rpgpe/v1/rpgpe.pb.h"

namespace rpgpe {
namespace {

using ::testing::ElementsAre;
using ::testing::HasSubstr;
using ::testing::SizeIs;

MATCHER_P(StatusIs, code, "has status code " + absl::StatusCodeToString(code)) {
  const absl::Status& status = arg;
  *result_listener << "which is " << status;
  return status.code() == code;
}

// Domain values are compared through their wire encoding (proto/convert.h;
// tests/convert_test.cc checks that it round-trips exactly).
v1::JobSpec Wire(const JobSpec& v) { return JobSpecToProto(v); }
v1::IterationRecord Wire(const IterationRecord& v) { return IterationRecordToProto(v); }
v1::TrainerState Wire(const TrainerState& v) { return TrainerStateToProto(v); }
v1::JobResult Wire(const TrainingResult& v) { return TrainingResultToProto(v); }

MATCHER_P(Equals, expected, "equals " + Wire(expected).ShortDebugString()) {
  if (google::protobuf::util::MessageDifferencer::Equals(Wire(arg), Wire(expected))) return true;
  *result_listener << "which is " << Wire(arg).ShortDebugString();
  return false;
}

// The spec of a job named `name` (the store keeps specs as given: this one
// need not be valid for training).
JobSpec Spec(const std::string& name) {
  JobSpec spec;
  spec.problem.env = {"lq", {{"a", 0.9}, {"b", 0.1}}};
  spec.method = Method::kRPgpeOb;
  spec.samples = 10;
  spec.iterations = 50;
  spec.problem.seed = 7 + name.size();  // distinct for names of distinct lengths
  return spec;
}

// Record and checkpoint of iteration `i`, distinct for every i.
IterationRecord Record(int64_t i) {
  IterationRecord record;
  record.iteration = i;
  record.before.eta = Eigen::VectorXd::Constant(1, 0.5 * i);
  record.before.tau = Eigen::VectorXd::Constant(1, 1.0 + i);
  record.after.eta = Eigen::VectorXd::Constant(1, 0.5 * i + 0.25);
  record.after.tau = Eigen::VectorXd::Constant(1, 1.0 + i);
  record.returns.resize(10);
  for (int n = 0; n < 10; ++n) record.returns[n] = -100.0 + i + 0.01 * n;
  record.mean_return = -100.0 + i;
  record.lambda = 1e-6;
  if (i % 5 == 0) record.test_return = -90.0 + i;
  return record;
}

TrainerState State(int64_t after_iteration) {
  TrainerState state;
  state.iteration = after_iteration + 1;
  state.dist.eta = Eigen::VectorXd::Constant(1, 0.5 * after_iteration + 0.25);
  state.dist.tau = Eigen::VectorXd::Constant(1, 1.0 + after_iteration);
  state.lambda = 1e-6;
  state.previous_mean_return = -100.0 + after_iteration;
  return state;
}

TrainingResult Result(std::vector<double> eta, std::vector<double> tau, double test_return,
                      int64_t iterations) {
  TrainingResult result;
  result.dist.eta = Eigen::Map<Eigen::VectorXd>(eta.data(), eta.size());
  result.dist.tau = Eigen::Map<Eigen::VectorXd>(tau.data(), tau.size());
  result.test_return = test_return;
  result.iterations = iterations;
  return result;
}

void ExpectSameJob(const StoredJob& actual, const StoredJob& expected) {
  EXPECT_EQ(actual.id, expected.id);
  EXPECT_EQ(actual.name, expected.name);
  EXPECT_THAT(actual.spec, Equals(expected.spec));
  EXPECT_EQ(actual.state, expected.state);
  EXPECT_EQ(actual.error, expected.error);
  EXPECT_EQ(actual.iterations_done, expected.iterations_done);
  ASSERT_EQ(actual.checkpoint.has_value(), expected.checkpoint.has_value());
  if (actual.checkpoint) {
    EXPECT_THAT(*actual.checkpoint, Equals(*expected.checkpoint));
  }
  ASSERT_EQ(actual.latest.has_value(), expected.latest.has_value());
  if (actual.latest) {
    EXPECT_THAT(*actual.latest, Equals(*expected.latest));
  }
  ASSERT_EQ(actual.result.has_value(), expected.result.has_value());
  if (actual.result) {
    EXPECT_THAT(*actual.result, Equals(*expected.result));
  }
  EXPECT_EQ(actual.created_unix_ms, expected.created_unix_ms);
  EXPECT_EQ(actual.updated_unix_ms, expected.updated_unix_ms);
}

// n of "j-<prefix>-<n>" (prefix: five of [0-9a-z] without i, l, o, u); -1
// when `id` has another form.
int64_t IdNumber(const std::string& id) {
  int64_t n = -1;
  constexpr absl::string_view kAlphabet = "0123456789abcdefghjkmnpqrstvwxyz";
  if (id.size() < 9 || id.rfind("j-", 0) != 0 || id[7] != '-') return -1;
  for (int i = 2; i < 7; ++i) {
    if (kAlphabet.find(id[i]) == absl::string_view::npos) return -1;
  }
  if (!absl::SimpleAtoi(id.substr(8), &n)) return -1;
  return n;
}

// A raw SQLite connection to the test database, for inspecting and
// tampering with it behind the store's back.
class RawDb {
 public:
  explicit RawDb(const std::string& path) {
    if (sqlite3_open_v2(path.c_str(), &db_, SQLITE_OPEN_READWRITE | SQLITE_OPEN_CREATE, nullptr) !=
        SQLITE_OK) {
      ADD_FAILURE() << "cannot open " << path << ": " << sqlite3_errmsg(db_);
    }
    sqlite3_busy_timeout(db_, 10000);
  }
  ~RawDb() { sqlite3_close_v2(db_); }

  void Exec(const std::string& sql) {
    char* error = nullptr;
    if (sqlite3_exec(db_, sql.c_str(), nullptr, nullptr, &error) != SQLITE_OK) {
      ADD_FAILURE() << sql << ": " << (error != nullptr ? error : "?");
    }
    sqlite3_free(error);
  }
  // The first column of the first row of `sql` as text ("" when none).
  std::string QueryText(const std::string& sql) {
    sqlite3_stmt* stmt = nullptr;
    std::string value;
    if (sqlite3_prepare_v2(db_, sql.c_str(), -1, &stmt, nullptr) != SQLITE_OK) {
      ADD_FAILURE() << sql << ": " << sqlite3_errmsg(db_);
    } else if (sqlite3_step(stmt) == SQLITE_ROW && sqlite3_column_text(stmt, 0) != nullptr) {
      value = reinterpret_cast<const char*>(sqlite3_column_text(stmt, 0));
    }
    sqlite3_finalize(stmt);
    return value;
  }

 private:
  sqlite3* db_ = nullptr;
};

class JobStoreTest : public ::testing::Test {
 protected:
  void SetUp() override {
    const ::testing::TestInfo* info = ::testing::UnitTest::GetInstance()->current_test_info();
    dir_ =
        std::filesystem::path(::testing::TempDir()) /
        absl::StrCat("job_store_test_", getpid(), "_", info->test_suite_name(), "_", info->name());
    std::filesystem::remove_all(dir_);
    std::filesystem::create_directories(dir_);
    path_ = (dir_ / "jobs.db").string();
  }
  void TearDown() override {
    std::error_code ignored;
    std::filesystem::remove_all(dir_, ignored);
  }

  // Opens the store at path_; null (and a test failure) on error.
  std::unique_ptr<JobStore> Open() {
    absl::StatusOr<std::unique_ptr<JobStore>> store = OpenSqliteJobStore(path_);
    if (!store.ok()) {
      ADD_FAILURE() << "OpenSqliteJobStore(" << path_ << "): " << store.status();
      return nullptr;
    }
    return *std::move(store);
  }

  // Commits iterations [begin, end) of `id` at time 1000 + i.
  static void CommitRange(JobStore& store, const std::string& id, int64_t begin, int64_t end) {
    for (int64_t i = begin; i < end; ++i) {
      ASSERT_TRUE(store.CommitIteration(id, Record(i), State(i), 1000 + i).ok()) << i;
    }
  }

  // The id CreateJob gives the n-th job of the store at path_: "j-<its
  // prefix>-<n>" (the prefix read once per test from the store).
  std::string Id(int n) {
    if (prefix_.empty()) {
      absl::StatusOr<std::unique_ptr<JobStore>> store = OpenSqliteJobStore(path_);
      if (!store.ok()) {
        ADD_FAILURE() << "OpenSqliteJobStore(" << path_ << "): " << store.status();
        return "";
      }
      prefix_ = (*store)->id_prefix();
    }
    return absl::StrCat("j-", prefix_, "-", n);
  }

  std::filesystem::path dir_;
  std::string path_;
  std::string prefix_;
};

TEST_F(JobStoreTest, CreateGetAndList) {
  std::unique_ptr<JobStore> store = Open();
  ASSERT_NE(store, nullptr);
  std::vector<std::string> ids;
  for (int k = 0; k < 3; ++k) {
    absl::StatusOr<std::string> id =
        store->CreateJob(Spec(absl::StrCat("job", k)), absl::StrCat("job", k), 100 + k);
    ASSERT_TRUE(id.ok()) << id.status();
    ids.push_back(*id);
  }
  EXPECT_THAT(ids, ElementsAre(Id(1), Id(2), Id(3)));

  absl::StatusOr<StoredJob> job = store->GetJob(Id(2));
  ASSERT_TRUE(job.ok()) << job.status();
  EXPECT_EQ(job->id, Id(2));
  EXPECT_EQ(job->name, "job1");
  EXPECT_THAT(job->spec, Equals(Spec("job1")));
  EXPECT_EQ(job->state, JobState::kPending);
  EXPECT_EQ(job->error, "");
  EXPECT_EQ(job->iterations_done, 0);
  EXPECT_FALSE(job->checkpoint.has_value());
  EXPECT_FALSE(job->latest.has_value());
  EXPECT_FALSE(job->result.has_value());
  EXPECT_EQ(job->created_unix_ms, 101);
  EXPECT_EQ(job->updated_unix_ms, 101);

  absl::StatusOr<std::vector<StoredJob>> jobs = store->ListJobs();
  ASSERT_TRUE(jobs.ok()) << jobs.status();
  ASSERT_THAT(*jobs, SizeIs(3));
  for (int k = 0; k < 3; ++k) {
    EXPECT_EQ((*jobs)[k].id, ids[k]);
    EXPECT_THAT((*jobs)[k].spec, Equals(Spec(absl::StrCat("job", k))));
    EXPECT_EQ((*jobs)[k].created_unix_ms, 100 + k);
  }
  absl::StatusOr<std::vector<IterationRecord>> history = store->History(Id(1));
  ASSERT_TRUE(history.ok()) << history.status();
  EXPECT_THAT(*history, SizeIs(0));
}

TEST_F(JobStoreTest, EmptyStoreListsNothing) {
  std::unique_ptr<JobStore> store = Open();
  ASSERT_NE(store, nullptr);
  absl::StatusOr<std::vector<StoredJob>> jobs = store->ListJobs();
  ASSERT_TRUE(jobs.ok()) << jobs.status();
  EXPECT_THAT(*jobs, SizeIs(0));
}

TEST_F(JobStoreTest, IdsAreUniqueAndMonotonicAcrossReopen) {
  std::vector<std::string> ids;
  for (int session = 0; session < 3; ++session) {
    std::unique_ptr<JobStore> store = Open();
    ASSERT_NE(store, nullptr);
    for (int k = 0; k < 2; ++k) {
      absl::StatusOr<std::string> id = store->CreateJob(Spec("x"), "x", session);
      ASSERT_TRUE(id.ok()) << id.status();
      ids.push_back(*id);
    }
  }
  ASSERT_THAT(ids, SizeIs(6));
  for (size_t k = 0; k < ids.size(); ++k) {
    EXPECT_EQ(IdNumber(ids[k]), static_cast<int64_t>(k) + 1) << ids[k];
  }
  EXPECT_EQ(std::set<std::string>(ids.begin(), ids.end()).size(), ids.size());
}

TEST_F(JobStoreTest, CommitsInOrder) {
  std::unique_ptr<JobStore> store = Open();
  ASSERT_NE(store, nullptr);
  absl::StatusOr<std::string> id = store->CreateJob(Spec("a"), "a", 10);
  ASSERT_TRUE(id.ok()) << id.status();
  absl::StatusOr<std::string> other = store->CreateJob(Spec("b"), "b", 11);
  ASSERT_TRUE(other.ok()) << other.status();
  CommitRange(*store, *id, 0, 5);

  absl::StatusOr<StoredJob> job = store->GetJob(*id);
  ASSERT_TRUE(job.ok()) << job.status();
  EXPECT_EQ(job->iterations_done, 5);
  ASSERT_TRUE(job->checkpoint.has_value());
  EXPECT_THAT(*job->checkpoint, Equals(State(4)));
  ASSERT_TRUE(job->latest.has_value());
  EXPECT_THAT(*job->latest, Equals(Record(4)));
  EXPECT_EQ(job->created_unix_ms, 10);
  EXPECT_EQ(job->updated_unix_ms, 1004);

  absl::StatusOr<std::vector<IterationRecord>> history = store->History(*id);
  ASSERT_TRUE(history.ok()) << history.status();
  ASSERT_THAT(*history, SizeIs(5));
  for (int i = 0; i < 5; ++i) EXPECT_THAT((*history)[i], Equals(Record(i)));

  // The other job is untouched.
  absl::StatusOr<StoredJob> untouched = store->GetJob(*other);
  ASSERT_TRUE(untouched.ok()) << untouched.status();
  EXPECT_EQ(untouched->iterations_done, 0);
  EXPECT_FALSE(untouched->latest.has_value());

  // ListJobs carries the latest record too.
  absl::StatusOr<std::vector<StoredJob>> jobs = store->ListJobs();
  ASSERT_TRUE(jobs.ok()) << jobs.status();
  ASSERT_THAT(*jobs, SizeIs(2));
  ExpectSameJob((*jobs)[0], *job);
}

TEST_F(JobStoreTest, OutOfOrderAndDuplicateCommitsAreRejected) {
  std::unique_ptr<JobStore> store = Open();
  ASSERT_NE(store, nullptr);
  absl::StatusOr<std::string> id = store->CreateJob(Spec("a"), "a", 10);
  ASSERT_TRUE(id.ok()) << id.status();

  absl::Status gap = store->CommitIteration(*id, Record(1), State(1), 50);
  EXPECT_THAT(gap, StatusIs(absl::StatusCode::kFailedPrecondition));
  EXPECT_THAT(gap.message(), HasSubstr("iteration 1 committed out of order, expected 0"));

  CommitRange(*store, *id, 0, 2);
  absl::StatusOr<StoredJob> before = store->GetJob(*id);
  ASSERT_TRUE(before.ok()) << before.status();

  absl::Status skip = store->CommitIteration(*id, Record(3), State(3), 60);
  EXPECT_THAT(skip, StatusIs(absl::StatusCode::kFailedPrecondition));
  EXPECT_EQ(skip.message(),
            absl::StrCat("job ", *id, ": iteration 3 committed out of order, expected 2"));
  for (int64_t i : {1, 0, -1}) {
    absl::Status dup = store->CommitIteration(*id, Record(i), State(i), 70);
    EXPECT_THAT(dup, StatusIs(absl::StatusCode::kFailedPrecondition)) << i;
    EXPECT_THAT(dup.message(), HasSubstr("expected 2"));
  }

  absl::StatusOr<StoredJob> after = store->GetJob(*id);
  ASSERT_TRUE(after.ok()) << after.status();
  ExpectSameJob(*after, *before);
  absl::StatusOr<std::vector<IterationRecord>> history = store->History(*id);
  ASSERT_TRUE(history.ok()) << history.status();
  EXPECT_THAT(*history, ElementsAre(Equals(Record(0)), Equals(Record(1))));

  // The next one in order still commits.
  CommitRange(*store, *id, 2, 3);
}

TEST_F(JobStoreTest, CheckpointMustContinueAtTheNextIteration) {
  std::unique_ptr<JobStore> store = Open();
  ASSERT_NE(store, nullptr);
  absl::StatusOr<std::string> id = store->CreateJob(Spec("a"), "a", 10);
  ASSERT_TRUE(id.ok()) << id.status();
  absl::Status s = store->CommitIteration(*id, Record(0), State(3), 20);
  EXPECT_THAT(s, StatusIs(absl::StatusCode::kInvalidArgument));
  absl::StatusOr<StoredJob> job = store->GetJob(*id);
  ASSERT_TRUE(job.ok()) << job.status();
  EXPECT_EQ(job->iterations_done, 0);
  EXPECT_EQ(job->updated_unix_ms, 10);
}

TEST_F(JobStoreTest, StateTransitionsAndFinalStates) {
  std::unique_ptr<JobStore> store = Open();
  ASSERT_NE(store, nullptr);
  absl::StatusOr<std::string> id = store->CreateJob(Spec("a"), "a", 10);
  ASSERT_TRUE(id.ok()) << id.status();

  int64_t now = 20;
  for (JobState state : {JobState::kWaitingForWorkers, JobState::kRunning, JobState::kPending,
                         JobState::kRunning, JobState::kRunning}) {
    ASSERT_TRUE(store->SetState(*id, state, "", ++now).ok()) << JobStateName(state);
    absl::StatusOr<StoredJob> job = store->GetJob(*id);
    ASSERT_TRUE(job.ok()) << job.status();
    EXPECT_EQ(job->state, state);
    EXPECT_EQ(job->updated_unix_ms, now);
  }
  CommitRange(*store, *id, 0, 2);

  // SUCCEEDED only through Finish; invalid values never.
  EXPECT_THAT(store->SetState(*id, JobState::kSucceeded, "", 40),
              StatusIs(absl::StatusCode::kInvalidArgument));
  EXPECT_THAT(store->SetState(*id, static_cast<JobState>(0), "", 40),
              StatusIs(absl::StatusCode::kInvalidArgument));
  EXPECT_THAT(store->SetState(*id, static_cast<JobState>(99), "", 40),
              StatusIs(absl::StatusCode::kInvalidArgument));

  ASSERT_TRUE(store->SetState(*id, JobState::kFailed, "worker pool gone", 50).ok());
  absl::StatusOr<StoredJob> failed = store->GetJob(*id);
  ASSERT_TRUE(failed.ok()) << failed.status();
  EXPECT_EQ(failed->state, JobState::kFailed);
  EXPECT_EQ(failed->error, "worker pool gone");
  EXPECT_EQ(failed->iterations_done, 2);

  // A final state is final: no state change, no commit, no finish.
  for (JobState state :
       {JobState::kRunning, JobState::kPending, JobState::kCancelled, JobState::kFailed}) {
    absl::Status s = store->SetState(*id, state, "again", 60);
    EXPECT_THAT(s, StatusIs(absl::StatusCode::kFailedPrecondition)) << JobStateName(state);
    EXPECT_THAT(s.message(), HasSubstr("already failed"));
  }
  EXPECT_THAT(store->CommitIteration(*id, Record(2), State(2), 60),
              StatusIs(absl::StatusCode::kFailedPrecondition));
  EXPECT_THAT(store->Finish(*id, TrainingResult(), 60),
              StatusIs(absl::StatusCode::kFailedPrecondition));
  absl::StatusOr<StoredJob> still = store->GetJob(*id);
  ASSERT_TRUE(still.ok()) << still.status();
  ExpectSameJob(*still, *failed);

  // CANCELLED is final as well.
  absl::StatusOr<std::string> other = store->CreateJob(Spec("b"), "b", 10);
  ASSERT_TRUE(other.ok()) << other.status();
  ASSERT_TRUE(store->SetState(*other, JobState::kCancelled, "", 70).ok());
  EXPECT_THAT(store->SetState(*other, JobState::kRunning, "", 80),
              StatusIs(absl::StatusCode::kFailedPrecondition));
  EXPECT_THAT(store->CommitIteration(*other, Record(0), State(0), 80),
              StatusIs(absl::StatusCode::kFailedPrecondition));
  absl::StatusOr<StoredJob> cancelled = store->GetJob(*other);
  ASSERT_TRUE(cancelled.ok()) << cancelled.status();
  EXPECT_EQ(cancelled->state, JobState::kCancelled);
  EXPECT_EQ(cancelled->iterations_done, 0);
  EXPECT_EQ(cancelled->updated_unix_ms, 70);
}

TEST_F(JobStoreTest, FinishStoresResult) {
  std::unique_ptr<JobStore> store = Open();
  ASSERT_NE(store, nullptr);
  absl::StatusOr<std::string> id = store->CreateJob(Spec("a"), "a", 10);
  ASSERT_TRUE(id.ok()) << id.status();
  ASSERT_TRUE(store->SetState(*id, JobState::kRunning, "", 11).ok());
  CommitRange(*store, *id, 0, 3);

  const TrainingResult result = Result({1.5}, {0.25}, -12.5, 3);
  ASSERT_TRUE(store->Finish(*id, result, 2000).ok());

  absl::StatusOr<StoredJob> job = store->GetJob(*id);
  ASSERT_TRUE(job.ok()) << job.status();
  EXPECT_EQ(job->state, JobState::kSucceeded);
  EXPECT_EQ(job->error, "");
  ASSERT_TRUE(job->result.has_value());
  EXPECT_THAT(*job->result, Equals(result));
  EXPECT_EQ(job->updated_unix_ms, 2000);
  EXPECT_EQ(job->iterations_done, 3);

  const TrainingResult other_result = Result({}, {}, 1.0, 0);
  EXPECT_THAT(store->Finish(*id, other_result, 3000),
              StatusIs(absl::StatusCode::kFailedPrecondition));
  EXPECT_THAT(store->SetState(*id, JobState::kCancelled, "", 3000),
              StatusIs(absl::StatusCode::kFailedPrecondition));
  absl::StatusOr<StoredJob> again = store->GetJob(*id);
  ASSERT_TRUE(again.ok()) << again.status();
  ExpectSameJob(*again, *job);
}

// Empty messages serialize to zero bytes; they must come back as present
// (an empty BLOB), not as missing (NULL).
TEST_F(JobStoreTest, EmptyMessagesRoundTrip) {
  std::unique_ptr<JobStore> store = Open();
  ASSERT_NE(store, nullptr);
  absl::StatusOr<std::string> id = store->CreateJob(JobSpec(), "", 0);
  ASSERT_TRUE(id.ok()) << id.status();
  TrainerState next;
  next.iteration = 1;
  ASSERT_TRUE(store->CommitIteration(*id, IterationRecord(), next, 0).ok());
  ASSERT_TRUE(store->Finish(*id, TrainingResult(), 0).ok());

  store = Open();
  ASSERT_NE(store, nullptr);
  absl::StatusOr<StoredJob> job = store->GetJob(*id);
  ASSERT_TRUE(job.ok()) << job.status();
  EXPECT_THAT(job->spec, Equals(JobSpec()));
  ASSERT_TRUE(job->latest.has_value());
  EXPECT_THAT(*job->latest, Equals(IterationRecord()));
  ASSERT_TRUE(job->checkpoint.has_value());
  EXPECT_THAT(*job->checkpoint, Equals(next));
  ASSERT_TRUE(job->result.has_value());
  EXPECT_THAT(*job->result, Equals(TrainingResult()));
}

TEST_F(JobStoreTest, ReopenKeepsEverything) {
  std::vector<StoredJob> before;
  std::vector<std::vector<IterationRecord>> histories;
  {
    std::unique_ptr<JobStore> store = Open();
    ASSERT_NE(store, nullptr);
    for (int k = 0; k < 4; ++k) {
      absl::StatusOr<std::string> id =
          store->CreateJob(Spec(absl::StrCat("job", k)), absl::StrCat("job", k), 10 * k);
      ASSERT_TRUE(id.ok()) << id.status();
      CommitRange(*store, *id, 0, 3 * k);
    }
    ASSERT_TRUE(store->SetState(Id(2), JobState::kRunning, "", 500).ok());
    ASSERT_TRUE(store->SetState(Id(3), JobState::kFailed, "diverged", 600).ok());
    ASSERT_TRUE(store->Finish(Id(4), Result({3.0}, {}, 0.0, 9), 700).ok());

    absl::StatusOr<std::vector<StoredJob>> jobs = store->ListJobs();
    ASSERT_TRUE(jobs.ok()) << jobs.status();
    before = *jobs;
    for (const StoredJob& job : before) {
      absl::StatusOr<std::vector<IterationRecord>> history = store->History(job.id);
      ASSERT_TRUE(history.ok()) << history.status();
      histories.push_back(*history);
    }
  }  // the store closes here

  std::unique_ptr<JobStore> store = Open();
  ASSERT_NE(store, nullptr);
  absl::StatusOr<std::vector<StoredJob>> jobs = store->ListJobs();
  ASSERT_TRUE(jobs.ok()) << jobs.status();
  ASSERT_EQ(jobs->size(), before.size());
  for (size_t k = 0; k < before.size(); ++k) {
    ExpectSameJob((*jobs)[k], before[k]);
    absl::StatusOr<StoredJob> job = store->GetJob(before[k].id);
    ASSERT_TRUE(job.ok()) << job.status();
    ExpectSameJob(*job, before[k]);
    absl::StatusOr<std::vector<IterationRecord>> history = store->History(before[k].id);
    ASSERT_TRUE(history.ok()) << history.status();
    ASSERT_EQ(history->size(), histories[k].size());
    for (size_t i = 0; i < histories[k].size(); ++i) {
      EXPECT_THAT((*history)[i], Equals(histories[k][i]));
    }
  }
  EXPECT_EQ(before[3].state, JobState::kSucceeded);
  EXPECT_EQ(before[2].error, "diverged");
  EXPECT_EQ(before[3].iterations_done, 9);
  // Commits continue where they stopped.
  CommitRange(*store, Id(2), 3, 4);
}

// Expects the job to hold exactly iterations 0..n-1 as Record/State made
// them, with consistent checkpoint and latest record.
void ExpectCommitted(JobStore& store, const std::string& id, int64_t n) {
  absl::StatusOr<StoredJob> job = store.GetJob(id);
  ASSERT_TRUE(job.ok()) << job.status();
  EXPECT_EQ(job->iterations_done, n);
  if (n > 0) {
    ASSERT_TRUE(job->checkpoint.has_value());
    EXPECT_THAT(*job->checkpoint, Equals(State(n - 1)));
    ASSERT_TRUE(job->latest.has_value());
    EXPECT_THAT(*job->latest, Equals(Record(n - 1)));
  } else {
    EXPECT_FALSE(job->checkpoint.has_value());
    EXPECT_FALSE(job->latest.has_value());
  }
  absl::StatusOr<std::vector<IterationRecord>> history = store.History(id);
  ASSERT_TRUE(history.ok()) << history.status();
  ASSERT_EQ(static_cast<int64_t>(history->size()), n);
  for (int64_t i = 0; i < n; ++i) EXPECT_THAT((*history)[i], Equals(Record(i)));
}

// The child opens the store, commits K iterations and is SIGKILLed right
// after the K-th CommitIteration returned: the parent sees exactly those K.
TEST_F(JobStoreTest, CommittedIterationsSurviveSigkill) {
  constexpr int64_t kCommitted = 7;
  {
    std::unique_ptr<JobStore> store = Open();
    ASSERT_NE(store, nullptr);
    ASSERT_TRUE(store->CreateJob(Spec("a"), "a", 1).ok());
  }
  const pid_t pid = fork();
  ASSERT_GE(pid, 0);
  if (pid == 0) {
    // Child: no gtest assertions; failures are exit codes.
    absl::StatusOr<std::unique_ptr<JobStore>> store = OpenSqliteJobStore(path_);
    if (!store.ok()) _exit(10);
    absl::StatusOr<std::string> created = (*store)->CreateJob(Spec("b"), "b", 2);
    if (!created.ok() || *created != Id(2)) _exit(11);
    if (!(*store)->SetState(Id(1), JobState::kRunning, "", 3).ok()) _exit(12);
    for (int64_t i = 0;; ++i) {
      if (!(*store)->CommitIteration(Id(1), Record(i), State(i), 1000 + i).ok()) _exit(13);
      if (i < 3 && !(*store)->CommitIteration(Id(2), Record(i), State(i), 1000 + i).ok()) {
        _exit(14);
      }
      if (i + 1 == kCommitted) raise(SIGKILL);
    }
  }
  int wstatus = 0;
  ASSERT_EQ(waitpid(pid, &wstatus, 0), pid);
  ASSERT_TRUE(WIFSIGNALED(wstatus)) << "child exited with " << WEXITSTATUS(wstatus);
  ASSERT_EQ(WTERMSIG(wstatus), SIGKILL);

  std::unique_ptr<JobStore> store = Open();
  ASSERT_NE(store, nullptr);
  ExpectCommitted(*store, Id(1), kCommitted);
  ExpectCommitted(*store, Id(2), 3);
  absl::StatusOr<StoredJob> job = store->GetJob(Id(1));
  ASSERT_TRUE(job.ok()) << job.status();
  EXPECT_EQ(job->state, JobState::kRunning);
  EXPECT_EQ(job->updated_unix_ms, 1000 + kCommitted - 1);
  // The next id after the crash is still fresh.
  absl::StatusOr<std::string> next = store->CreateJob(Spec("c"), "c", 4);
  ASSERT_TRUE(next.ok()) << next.status();
  EXPECT_EQ(*next, Id(3));
  CommitRange(*store, Id(1), kCommitted, kCommitted + 1);
  EXPECT_EQ(RawDb(path_).QueryText("PRAGMA integrity_check"), "ok");
}

// The parent SIGKILLs a child that commits as fast as it can, at whatever
// point the child is in (possibly inside a transaction): every acknowledged
// iteration is there, and the job is consistent (no partial iteration).
TEST_F(JobStoreTest, KillAtAnArbitraryPointLeavesAConsistentJob) {
  constexpr int64_t kAcks = 25;
  {
    std::unique_ptr<JobStore> store = Open();
    ASSERT_NE(store, nullptr);
    ASSERT_TRUE(store->CreateJob(Spec("a"), "a", 1).ok());
  }
  int fds[2];
  ASSERT_EQ(pipe(fds), 0);
  const pid_t pid = fork();
  ASSERT_GE(pid, 0);
  if (pid == 0) {
    close(fds[0]);
    absl::StatusOr<std::unique_ptr<JobStore>> store = OpenSqliteJobStore(path_);
    if (!store.ok()) _exit(10);
    for (int64_t i = 0; i < 100000; ++i) {
      if (!(*store)->CommitIteration(Id(1), Record(i), State(i), i).ok()) _exit(11);
      if (write(fds[1], &i, sizeof(i)) != sizeof(i)) _exit(12);
    }
    _exit(0);
  }
  close(fds[1]);
  int64_t acked = -1;
  for (int64_t n = 0; n < kAcks; ++n) {
    int64_t i = -1;
    ASSERT_EQ(read(fds[0], &i, sizeof(i)), static_cast<ssize_t>(sizeof(i)));
    ASSERT_EQ(i, n);
    acked = i;
  }
  ASSERT_EQ(kill(pid, SIGKILL), 0);
  int wstatus = 0;
  ASSERT_EQ(waitpid(pid, &wstatus, 0), pid);
  close(fds[0]);
  ASSERT_TRUE(WIFSIGNALED(wstatus)) << "child exited with " << WEXITSTATUS(wstatus);

  std::unique_ptr<JobStore> store = Open();
  ASSERT_NE(store, nullptr);
  absl::StatusOr<StoredJob> job = store->GetJob(Id(1));
  ASSERT_TRUE(job.ok()) << job.status();
  EXPECT_GE(job->iterations_done, acked + 1);
  ExpectCommitted(*store, Id(1), job->iterations_done);
  EXPECT_EQ(RawDb(path_).QueryText("PRAGMA integrity_check"), "ok");
}

TEST_F(JobStoreTest, ConcurrentCommitsToDifferentJobs) {
  constexpr int kThreads = 8;
  constexpr int64_t kIterations = 20;
  std::unique_ptr<JobStore> store = Open();
  ASSERT_NE(store, nullptr);
  std::vector<std::string> ids(kThreads);
  std::atomic<int> failures{0};
  std::vector<std::thread> threads;
  for (int t = 0; t < kThreads; ++t) {
    threads.emplace_back([&, t] {
      absl::StatusOr<std::string> id =
          store->CreateJob(Spec(absl::StrCat("t", t)), absl::StrCat("t", t), t);
      if (!id.ok()) {
        ++failures;
        return;
      }
      ids[t] = *id;
      for (int64_t i = 0; i < kIterations; ++i) {
        if (!store->CommitIteration(*id, Record(i), State(i), i).ok()) ++failures;
        // Readers interleave with the writers.
        absl::StatusOr<StoredJob> job = store->GetJob(*id);
        if (!job.ok() || job->iterations_done != i + 1) ++failures;
        if (i % 5 == 0 && !store->ListJobs().ok()) ++failures;
        if (i % 7 == 0) {
          absl::StatusOr<std::vector<IterationRecord>> history = store->History(*id);
          if (!history.ok() || static_cast<int64_t>(history->size()) != i + 1) ++failures;
        }
      }
    });
  }
  for (std::thread& thread : threads) thread.join();
  EXPECT_EQ(failures.load(), 0);
  EXPECT_EQ(std::set<std::string>(ids.begin(), ids.end()).size(), static_cast<size_t>(kThreads));
  for (const std::string& id : ids) ExpectCommitted(*store, id, kIterations);
  absl::StatusOr<std::vector<StoredJob>> jobs = store->ListJobs();
  ASSERT_TRUE(jobs.ok()) << jobs.status();
  ASSERT_THAT(*jobs, SizeIs(kThreads));
  for (int k = 0; k < kThreads; ++k) EXPECT_EQ((*jobs)[k].id, Id(k + 1));
}

// Concurrent commits of the same iteration of one job: exactly one wins.
TEST_F(JobStoreTest, ConcurrentDuplicateCommitsOneWins) {
  constexpr int kThreads = 6;
  std::unique_ptr<JobStore> store = Open();
  ASSERT_NE(store, nullptr);
  absl::StatusOr<std::string> id = store->CreateJob(Spec("a"), "a", 0);
  ASSERT_TRUE(id.ok()) << id.status();
  for (int64_t i = 0; i < 5; ++i) {
    std::atomic<int> ok{0};
    std::atomic<int> rejected{0};
    std::vector<std::thread> threads;
    for (int t = 0; t < kThreads; ++t) {
      threads.emplace_back([&] {
        absl::Status s = store->CommitIteration(*id, Record(i), State(i), i);
        if (s.ok()) {
          ++ok;
        } else if (s.code() == absl::StatusCode::kFailedPrecondition) {
          ++rejected;
        }
      });
    }
    for (std::thread& thread : threads) thread.join();
    EXPECT_EQ(ok.load(), 1);
    EXPECT_EQ(rejected.load(), kThreads - 1);
  }
  ExpectCommitted(*store, *id, 5);
}

TEST_F(JobStoreTest, UnknownIdsAreNotFound) {
  std::unique_ptr<JobStore> store = Open();
  ASSERT_NE(store, nullptr);
  ASSERT_TRUE(store->CreateJob(Spec("a"), "a", 0).ok());
  const std::string id = "j-42";
  absl::StatusOr<StoredJob> job = store->GetJob(id);
  EXPECT_THAT(job.status(), StatusIs(absl::StatusCode::kNotFound));
  EXPECT_EQ(job.status().message(), "job 'j-42' not found");
  EXPECT_THAT(store->History(id).status(), StatusIs(absl::StatusCode::kNotFound));
  EXPECT_THAT(store->CommitIteration(id, Record(0), State(0), 0),
              StatusIs(absl::StatusCode::kNotFound));
  EXPECT_THAT(store->SetState(id, JobState::kRunning, "", 0),
              StatusIs(absl::StatusCode::kNotFound));
  EXPECT_THAT(store->Finish(id, TrainingResult(), 0), StatusIs(absl::StatusCode::kNotFound));
  EXPECT_THAT(store->GetJob("").status(), StatusIs(absl::StatusCode::kNotFound));
  EXPECT_THAT(store->GetJob("j-1' OR '1'='1").status(), StatusIs(absl::StatusCode::kNotFound));
}

TEST_F(JobStoreTest, WalModeIsOn) {
  std::unique_ptr<JobStore> store = Open();
  ASSERT_NE(store, nullptr);
  ASSERT_TRUE(store->CreateJob(Spec("a"), "a", 0).ok());
  RawDb raw(path_);
  EXPECT_EQ(raw.QueryText("PRAGMA journal_mode"), "wal");
  EXPECT_EQ(raw.QueryText("PRAGMA user_version"), "3");
  EXPECT_NE(raw.QueryText("PRAGMA application_id"), "0");
  EXPECT_EQ(raw.QueryText("SELECT count(*) FROM jobs"), "1");
}

TEST_F(JobStoreTest, GarbageFileIsRejectedAndLeftAlone) {
  std::string garbage;
  for (int k = 0; k < 4096; ++k) garbage.push_back(static_cast<char>((k * 7919 + 13) % 251));
  for (const std::string& content : {garbage, std::string("just some text\n")}) {
    {
      std::ofstream out(path_, std::ios::binary | std::ios::trunc);
      out << content;
    }
    absl::StatusOr<std::unique_ptr<JobStore>> store = OpenSqliteJobStore(path_);
    ASSERT_FALSE(store.ok());
    EXPECT_THAT(store.status(), StatusIs(absl::StatusCode::kDataLoss));
    EXPECT_THAT(store.status().message(), HasSubstr(path_));
    std::ifstream in(path_, std::ios::binary);
    std::string after((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
    EXPECT_EQ(after, content) << "the file was modified";
  }
}

TEST_F(JobStoreTest, ForeignSqliteDatabaseIsRejected) {
  {
    RawDb raw(path_);
    raw.Exec("CREATE TABLE photos(id INTEGER PRIMARY KEY, name TEXT)");
  }
  absl::StatusOr<std::unique_ptr<JobStore>> store = OpenSqliteJobStore(path_);
  EXPECT_THAT(store.status(), StatusIs(absl::StatusCode::kDataLoss));
  EXPECT_THAT(store.status().message(), HasSubstr(path_));
  EXPECT_THAT(store.status().message(), HasSubstr("not an rpgpe"));
  // Not converted to WAL.
  EXPECT_EQ(RawDb(path_).QueryText("PRAGMA journal_mode"), "delete");

  // Another application's mark, no tables.
  const std::string other = (dir_ / "other.db").string();
  RawDb(other).Exec("PRAGMA application_id=12345");
  store = OpenSqliteJobStore(other);
  EXPECT_THAT(store.status(), StatusIs(absl::StatusCode::kDataLoss));
  EXPECT_THAT(store.status().message(), HasSubstr(other));
}

TEST_F(JobStoreTest, OtherSchemaVersionIsRejected) {
  ASSERT_NE(Open(), nullptr);
  RawDb(path_).Exec("PRAGMA user_version=99");
  absl::StatusOr<std::unique_ptr<JobStore>> store = OpenSqliteJobStore(path_);
  EXPECT_THAT(store.status(), StatusIs(absl::StatusCode::kFailedPrecondition));
  EXPECT_THAT(store.status().message(), HasSubstr("schema version 99"));
}

TEST_F(JobStoreTest, UnopenablePathIsUnavailable) {
  const std::string path = (dir_ / "no" / "such" / "dir" / "jobs.db").string();
  absl::StatusOr<std::unique_ptr<JobStore>> store = OpenSqliteJobStore(path);
  EXPECT_THAT(store.status(), StatusIs(absl::StatusCode::kUnavailable));
  EXPECT_THAT(store.status().message(), HasSubstr(path));
}

TEST_F(JobStoreTest, CorruptBlobsAreDataLossNamingJobAndColumn) {
  std::unique_ptr<JobStore> store = Open();
  ASSERT_NE(store, nullptr);
  ASSERT_TRUE(store->CreateJob(Spec("a"), "a", 0).ok());
  ASSERT_TRUE(store->CreateJob(Spec("b"), "b", 0).ok());
  CommitRange(*store, Id(2), 0, 2);
  RawDb raw(path_);

  raw.Exec(absl::StrCat("UPDATE jobs SET spec = x'ffffff' WHERE id = '", Id(1), "'"));
  absl::StatusOr<StoredJob> job = store->GetJob(Id(1));
  EXPECT_THAT(job.status(), StatusIs(absl::StatusCode::kDataLoss));
  EXPECT_THAT(job.status().message(), HasSubstr(Id(1)));
  EXPECT_THAT(job.status().message(), HasSubstr("spec"));
  EXPECT_THAT(store->ListJobs().status(), StatusIs(absl::StatusCode::kDataLoss));

  raw.Exec(absl::StrCat("UPDATE jobs SET checkpoint = x'ffffff' WHERE id = '", Id(2), "'"));
  job = store->GetJob(Id(2));
  EXPECT_THAT(job.status(), StatusIs(absl::StatusCode::kDataLoss));
  EXPECT_THAT(job.status().message(), HasSubstr("checkpoint"));

  raw.Exec(absl::StrCat("UPDATE iterations SET record = x'ffffff' WHERE job_id = '", Id(2),
                        "' AND iteration = 0"));
  absl::StatusOr<std::vector<IterationRecord>> history = store->History(Id(2));
  EXPECT_THAT(history.status(), StatusIs(absl::StatusCode::kDataLoss));
  EXPECT_THAT(history.status().message(), HasSubstr(Id(2)));
  EXPECT_THAT(history.status().message(), HasSubstr("record"));

  raw.Exec(absl::StrCat("UPDATE jobs SET state = 42 WHERE id = '", Id(2), "'"));
  EXPECT_THAT(store->GetJob(Id(2)).status(), StatusIs(absl::StatusCode::kDataLoss));
}

// An SQLite error in the middle of CommitIteration (here: a trigger that
// aborts the jobs update after the iterations row was inserted) rolls the
// whole iteration back.
TEST_F(JobStoreTest, FailedCommitWritesNothing) {
  std::unique_ptr<JobStore> store = Open();
  ASSERT_NE(store, nullptr);
  absl::StatusOr<std::string> id = store->CreateJob(Spec("a"), "a", 0);
  ASSERT_TRUE(id.ok()) << id.status();
  CommitRange(*store, *id, 0, 2);
  RawDb raw(path_);
  raw.Exec(
      "CREATE TRIGGER inject BEFORE UPDATE OF iterations_done ON jobs "
      "WHEN NEW.iterations_done = 3 BEGIN SELECT RAISE(ABORT, 'injected failure'); END");

  absl::Status s = store->CommitIteration(*id, Record(2), State(2), 50);
  EXPECT_THAT(s, StatusIs(absl::StatusCode::kInternal));
  EXPECT_THAT(s.message(), HasSubstr("injected failure"));
  ExpectCommitted(*store, *id, 2);
  EXPECT_EQ(raw.QueryText("SELECT count(*) FROM iterations"), "2");

  // The store is still usable, and the iteration commits once the fault is gone.
  raw.Exec("DROP TRIGGER inject");
  CommitRange(*store, *id, 2, 3);
  ExpectCommitted(*store, *id, 3);
}

// Record i without its d-sized vectors (what a policy that does not record
// iteration i commits, and what a kScalars read returns).
IterationRecord Scalars(int64_t i) {
  IterationRecord record = Record(i);
  record.before = SearchDistribution();
  record.after = SearchDistribution();
  record.direction = Eigen::VectorXd();
  return record;
}

// Record i with a direction too (every d-sized field set).
IterationRecord FullRecord(int64_t i) {
  IterationRecord record = Record(i);
  record.direction = Eigen::Vector2d(0.125 * i, -1.0 - i);
  return record;
}

IterationBatch Batch(const std::string& id, int64_t begin, int64_t end) {
  IterationBatch batch;
  batch.job_id = id;
  for (int64_t i = begin; i < end; ++i) batch.records.push_back(Record(i));
  batch.next = State(end - 1);
  return batch;
}

TEST_F(JobStoreTest, GroupCommitAcrossJobsCommitsAll) {
  std::unique_ptr<JobStore> store = Open();
  ASSERT_NE(store, nullptr);
  for (int k = 0; k < 3; ++k) ASSERT_TRUE(store->CreateJob(Spec("a"), "a", 0).ok());
  CommitRange(*store, Id(2), 0, 2);
  ASSERT_TRUE(store->CommitIterations({}, 5).ok());  // empty: nothing written
  ASSERT_TRUE(
      store->CommitIterations({Batch(Id(1), 0, 3), Batch(Id(2), 2, 4), Batch(Id(3), 0, 1)}, 77)
          .ok());
  ExpectCommitted(*store, Id(1), 3);
  ExpectCommitted(*store, Id(2), 4);
  ExpectCommitted(*store, Id(3), 1);
  for (const std::string& id : {Id(1), Id(2), Id(3)}) {
    absl::StatusOr<StoredJob> job = store->GetJob(id);
    ASSERT_TRUE(job.ok()) << job.status();
    EXPECT_EQ(job->updated_unix_ms, 77) << id;
  }
  // Two batches of one job apply in order.
  ASSERT_TRUE(store->CommitIterations({Batch(Id(3), 1, 2), Batch(Id(3), 2, 5)}, 78).ok());
  ExpectCommitted(*store, Id(3), 5);
  EXPECT_EQ(RawDb(path_).QueryText("SELECT count(*) FROM iterations"), "12");
}

TEST_F(JobStoreTest, GroupCommitWithOneBadBatchWritesNothing) {
  std::unique_ptr<JobStore> store = Open();
  ASSERT_NE(store, nullptr);
  for (int k = 0; k < 4; ++k) ASSERT_TRUE(store->CreateJob(Spec("a"), "a", 0).ok());
  CommitRange(*store, Id(2), 0, 2);
  ASSERT_TRUE(store->SetState(Id(4), JobState::kCancelled, "", 1).ok());
  absl::StatusOr<std::vector<StoredJob>> before = store->ListJobs();
  ASSERT_TRUE(before.ok()) << before.status();

  struct Case {
    std::vector<IterationBatch> bad;  // the last batch is the bad one
    absl::StatusCode code;
    std::string message;
  };
  IterationBatch bad_next = Batch(Id(3), 0, 2);
  bad_next.next = State(5);
  IterationBatch gap_inside = Batch(Id(3), 0, 1);
  gap_inside.records.push_back(Record(2));
  gap_inside.next = State(2);
  IterationBatch no_records;
  no_records.job_id = Id(3);
  no_records.next = State(0);
  const std::vector<Case> cases = {
      {{Batch(Id(1), 0, 2), Batch(Id(2), 3, 4)},
       absl::StatusCode::kFailedPrecondition,
       absl::StrCat("job ", Id(2), ": iteration 3 committed out of order, expected 2")},
      {{Batch(Id(1), 0, 2), Batch(Id(2), 1, 3)},
       absl::StatusCode::kFailedPrecondition,
       absl::StrCat("job ", Id(2), ": iteration 1 committed out of order, expected 2")},
      {{Batch(Id(1), 0, 2), gap_inside},
       absl::StatusCode::kFailedPrecondition,
       absl::StrCat("job ", Id(3), ": iteration 2 committed out of order, expected 1")},
      {{Batch(Id(1), 0, 2), Batch(Id(2), 2, 3), Batch(Id(4), 0, 1)},
       absl::StatusCode::kFailedPrecondition,
       absl::StrCat("job ", Id(4), " is cancelled; cannot commit iteration 0")},
      {{Batch(Id(1), 0, 2), Batch(Id(9), 0, 1)},
       absl::StatusCode::kNotFound,
       absl::StrCat("job \'", Id(9), "\' not found")},
      {{Batch(Id(1), 0, 2), bad_next},
       absl::StatusCode::kInvalidArgument,
       absl::StrCat("job ", Id(3),
                    ": the state after iteration 1 must continue at iteration 2, not 6")},
      {{Batch(Id(1), 0, 2), no_records},
       absl::StatusCode::kInvalidArgument,
       absl::StrCat("job ", Id(3), ": a batch of the group commit has no records")},
  };
  for (const Case& c : cases) {
    absl::Status s = store->CommitIterations(c.bad, 99);
    EXPECT_THAT(s, StatusIs(c.code)) << c.message;
    EXPECT_EQ(s.message(), c.message);
    absl::StatusOr<std::vector<StoredJob>> after = store->ListJobs();
    ASSERT_TRUE(after.ok()) << after.status();
    ASSERT_EQ(after->size(), before->size());
    for (size_t k = 0; k < before->size(); ++k) ExpectSameJob((*after)[k], (*before)[k]);
    EXPECT_EQ(RawDb(path_).QueryText("SELECT count(*) FROM iterations"), "2") << c.message;
  }
  ExpectCommitted(*store, Id(1), 0);
  ExpectCommitted(*store, Id(2), 2);
}

// A record without vectors is stored with vectors NULL and comes back
// without them; kScalars does not read the vectors column at all (a
// damaged vectors blob does not disturb it, while kAll reports it).
TEST_F(JobStoreTest, VectorsAreStoredApartAndScalarsReadsSkipThem) {
  std::unique_ptr<JobStore> store = Open();
  ASSERT_NE(store, nullptr);
  absl::StatusOr<std::string> id = store->CreateJob(Spec("a"), "a", 0);
  ASSERT_TRUE(id.ok()) << id.status();
  // Iterations 0 and 2 recorded with every vector, 1 and 3 without.
  for (int64_t i = 0; i < 4; ++i) {
    const IterationRecord record = i % 2 == 0 ? FullRecord(i) : Scalars(i);
    ASSERT_TRUE(store->CommitIteration(*id, record, State(i), i).ok()) << i;
  }
  RawDb raw(path_);
  EXPECT_EQ(raw.QueryText("SELECT group_concat(iteration) FROM iterations WHERE vectors IS NULL"),
            "1,3");

  absl::StatusOr<std::vector<IterationRecord>> all = store->History(*id);
  ASSERT_TRUE(all.ok()) << all.status();
  EXPECT_THAT(*all, ElementsAre(Equals(FullRecord(0)), Equals(Scalars(1)), Equals(FullRecord(2)),
                                Equals(Scalars(3))));
  absl::StatusOr<std::vector<IterationRecord>> range =
      store->HistoryRange(*id, 1, 3, RecordFields::kAll);
  ASSERT_TRUE(range.ok()) << range.status();
  EXPECT_THAT(*range, ElementsAre(Equals(Scalars(1)), Equals(FullRecord(2))));
  absl::StatusOr<std::vector<IterationRecord>> scalars =
      store->HistoryRange(*id, 0, 10, RecordFields::kScalars);
  ASSERT_TRUE(scalars.ok()) << scalars.status();
  EXPECT_THAT(*scalars, ElementsAre(Equals(Scalars(0)), Equals(Scalars(1)), Equals(Scalars(2)),
                                    Equals(Scalars(3))));
  // The latest record of GetJob carries its vectors.
  absl::StatusOr<StoredJob> job = store->GetJob(*id);
  ASSERT_TRUE(job.ok()) << job.status();
  ASSERT_TRUE(job->latest.has_value());
  EXPECT_THAT(*job->latest, Equals(Scalars(3)));

  raw.Exec("UPDATE iterations SET vectors = x'ffffff' WHERE iteration = 2");
  scalars = store->HistoryRange(*id, 0, 10, RecordFields::kScalars);
  ASSERT_TRUE(scalars.ok()) << scalars.status();
  EXPECT_THAT(*scalars, SizeIs(4));
  absl::StatusOr<std::vector<IterationRecord>> damaged =
      store->HistoryRange(*id, 0, 10, RecordFields::kAll);
  EXPECT_THAT(damaged.status(), StatusIs(absl::StatusCode::kDataLoss));
  EXPECT_THAT(damaged.status().message(), HasSubstr("iterations.vectors (iteration 2)"));
}

// The schema of version 1, as that version of the store created it.
constexpr const char* kVersion1Schema = R"sql(
PRAGMA application_id=1380992837;  -- "RPGE"
PRAGMA user_version=1;
CREATE TABLE meta(key TEXT PRIMARY KEY NOT NULL, value INTEGER NOT NULL);
CREATE TABLE jobs(
  id TEXT PRIMARY KEY NOT NULL,
  seq INTEGER NOT NULL UNIQUE,
  spec BLOB NOT NULL,
  state INTEGER NOT NULL,
  error TEXT NOT NULL DEFAULT '',
  iterations_done INTEGER NOT NULL DEFAULT 0,
  checkpoint BLOB,
  result BLOB,
  created_ms INTEGER NOT NULL,
  updated_ms INTEGER NOT NULL
);
CREATE TABLE iterations(
  job_id TEXT NOT NULL REFERENCES jobs(id) ON DELETE CASCADE,
  iteration INTEGER NOT NULL,
  record BLOB NOT NULL,
  state BLOB NOT NULL,
  PRIMARY KEY(job_id, iteration)
) WITHOUT ROWID;
INSERT INTO meta(key, value) VALUES('next_job_seq', 4);
)sql";

std::string Hex(const google::protobuf::Message& message) {
  return absl::StrCat("x'", absl::BytesToHexString(message.SerializeAsString()), "'");
}

// A version-1 file (written by hand from the version-1 schema: whole
// records, a state per iteration) opens migrated: same jobs, same
// histories, the per-iteration states gone, and commits continue.
TEST_F(JobStoreTest, Version1FileIsMigratedInPlace) {
  {
    RawDb raw(path_);
    raw.Exec(kVersion1Schema);
    // j-1: 3 iterations, running; j-2: none, pending; j-3: 2, succeeded.
    const int64_t done[] = {3, 0, 2};
    const int states[] = {3, 1, 4};
    for (int k = 0; k < 3; ++k) {
      const std::string id = absl::StrCat("j-", k + 1);
      raw.Exec(absl::StrCat(
          "INSERT INTO jobs VALUES('", id, "', ", k + 1, ", ",
          Hex(JobSpecToProto(Spec(absl::StrCat("job", k)), absl::StrCat("job", k))), ", ",
          states[k], ", '', ", done[k], ", ", done[k] > 0 ? Hex(Wire(State(done[k] - 1))) : "NULL",
          ", ", k == 2 ? Hex(Wire(Result({1.0}, {2.0}, -3.0, 2))) : "NULL", ", ", 10 * k, ", ",
          10 * k + 5, ")"));
      for (int64_t i = 0; i < done[k]; ++i) {
        raw.Exec(absl::StrCat("INSERT INTO iterations VALUES('", id, "', ", i, ", ",
                              Hex(Wire(i == 1 ? Scalars(i) : FullRecord(i))), ", ",
                              Hex(Wire(State(i))), ")"));
      }
    }
  }
  std::unique_ptr<JobStore> store = Open();
  ASSERT_NE(store, nullptr);
  {
    RawDb raw(path_);
    EXPECT_EQ(raw.QueryText("PRAGMA user_version"), "3");
    EXPECT_EQ(raw.QueryText("SELECT group_concat(name) FROM pragma_table_info('iterations')"),
              "job_id,iteration,record,vectors");
    EXPECT_EQ(raw.QueryText("SELECT count(*) FROM iterations"), "5");
    EXPECT_EQ(raw.QueryText("SELECT count(*) FROM iterations WHERE vectors IS NULL"), "2");
    EXPECT_EQ(raw.QueryText("PRAGMA integrity_check"), "ok");
  }
  const int64_t done[] = {3, 0, 2};
  absl::StatusOr<std::vector<StoredJob>> jobs = store->ListJobs();
  ASSERT_TRUE(jobs.ok()) << jobs.status();
  ASSERT_THAT(*jobs, SizeIs(3));
  for (int k = 0; k < 3; ++k) {
    const std::string id = absl::StrCat("j-", k + 1);
    const StoredJob& job = (*jobs)[k];
    EXPECT_EQ(job.id, id);
    EXPECT_EQ(job.name, absl::StrCat("job", k));
    EXPECT_THAT(job.spec, Equals(Spec(absl::StrCat("job", k))));
    EXPECT_EQ(job.iterations_done, done[k]);
    EXPECT_EQ(job.created_unix_ms, 10 * k);
    EXPECT_EQ(job.updated_unix_ms, 10 * k + 5);
    if (done[k] > 0) {
      ASSERT_TRUE(job.checkpoint.has_value());
      EXPECT_THAT(*job.checkpoint, Equals(State(done[k] - 1)));
    }
    absl::StatusOr<std::vector<IterationRecord>> history = store->History(id);
    ASSERT_TRUE(history.ok()) << history.status();
    ASSERT_EQ(static_cast<int64_t>(history->size()), done[k]);
    for (int64_t i = 0; i < done[k]; ++i) {
      EXPECT_THAT((*history)[i], Equals(i == 1 ? Scalars(i) : FullRecord(i))) << id << " " << i;
    }
  }
  EXPECT_EQ((*jobs)[0].state, JobState::kRunning);
  EXPECT_EQ((*jobs)[2].state, JobState::kSucceeded);
  ASSERT_TRUE((*jobs)[2].result.has_value());
  EXPECT_THAT(*(*jobs)[2].result, Equals(Result({1.0}, {2.0}, -3.0, 2)));
  CommitRange(*store, "j-1", 3, 4);
  absl::StatusOr<std::string> next = store->CreateJob(Spec("x"), "x", 0);
  ASSERT_TRUE(next.ok()) << next.status();
  EXPECT_EQ(*next, Id(4));
  // Reopening a migrated file changes nothing.
  store = Open();
  ASSERT_NE(store, nullptr);
  absl::StatusOr<std::vector<IterationRecord>> history = store->History("j-1");
  ASSERT_TRUE(history.ok()) << history.status();
  EXPECT_THAT(*history, SizeIs(4));
}

// A version-1 file whose record does not parse is not migrated: DataLoss
// naming the job and iteration, and the file stays version 1, untouched.
TEST_F(JobStoreTest, DamagedVersion1FileIsNotMigrated) {
  {
    RawDb raw(path_);
    raw.Exec(kVersion1Schema);
    raw.Exec(absl::StrCat("INSERT INTO jobs VALUES('j-1', 1, ", Hex(JobSpecToProto(Spec("a"))),
                          ", 3, '', 2, ", Hex(Wire(State(1))), ", NULL, 0, 0)"));
    raw.Exec(absl::StrCat("INSERT INTO iterations VALUES('j-1', 0, ", Hex(Wire(Record(0))), ", ",
                          Hex(Wire(State(0))), ")"));
    raw.Exec(absl::StrCat("INSERT INTO iterations VALUES('j-1', 1, x'ffffff', ",
                          Hex(Wire(State(1))), ")"));
  }
  absl::StatusOr<std::unique_ptr<JobStore>> store = OpenSqliteJobStore(path_);
  EXPECT_THAT(store.status(), StatusIs(absl::StatusCode::kDataLoss));
  EXPECT_THAT(store.status().message(), HasSubstr("job j-1"));
  EXPECT_THAT(store.status().message(), HasSubstr("iteration 1"));
  RawDb raw(path_);
  EXPECT_EQ(raw.QueryText("PRAGMA user_version"), "1");
  EXPECT_EQ(raw.QueryText("SELECT group_concat(name) FROM pragma_table_info('iterations')"),
            "job_id,iteration,record,state");
  EXPECT_EQ(raw.QueryText("SELECT count(*) FROM sqlite_schema WHERE name = 'iterations_v2'"), "0");
}

// Reads go through their own connection: while a CommitIterations holds
// the store's write transaction open (its test hook blocks inside it, after
// the rows are written and before COMMIT), GetJob, ListJobs, History and
// UnfinishedJobIds on another thread return, and see the last committed
// snapshot. With one shared connection they would wait for the writer's
// lock and this test would never finish.
TEST_F(JobStoreTest, ReadsDoNotWaitForAnOpenWriteTransaction) {
  absl::Notification inside, release;
  SqliteJobStoreOptions options;
  std::atomic<bool> block{false};
  options.inside_write_for_testing = [&] {
    if (!block.load()) return;
    inside.Notify();
    release.WaitForNotification();
  };
  absl::StatusOr<std::unique_ptr<JobStore>> opened = OpenSqliteJobStore(path_, options);
  ASSERT_TRUE(opened.ok()) << opened.status();
  JobStore& store = **opened;
  ASSERT_TRUE(store.CreateJob(Spec("a"), "a", 0).ok());
  CommitRange(store, Id(1), 0, 2);

  block = true;
  std::thread writer([&] { EXPECT_TRUE(store.CommitIterations({Batch(Id(1), 2, 5)}, 9).ok()); });
  inside.WaitForNotification();
  // The write lock is provably held: another connection cannot take it.
  {
    sqlite3* other = nullptr;
    ASSERT_EQ(sqlite3_open_v2(path_.c_str(), &other, SQLITE_OPEN_READWRITE, nullptr), SQLITE_OK);
    EXPECT_EQ(sqlite3_exec(other, "BEGIN IMMEDIATE", nullptr, nullptr, nullptr), SQLITE_BUSY);
    sqlite3_close_v2(other);
  }
  absl::StatusOr<StoredJob> job = store.GetJob(Id(1));
  ASSERT_TRUE(job.ok()) << job.status();
  EXPECT_EQ(job->iterations_done, 2);
  absl::StatusOr<std::vector<StoredJob>> jobs = store.ListJobs();
  ASSERT_TRUE(jobs.ok()) << jobs.status();
  EXPECT_THAT(*jobs, SizeIs(1));
  absl::StatusOr<std::vector<IterationRecord>> history = store.History(Id(1));
  ASSERT_TRUE(history.ok()) << history.status();
  EXPECT_THAT(*history, ElementsAre(Equals(Record(0)), Equals(Record(1))));
  absl::StatusOr<std::vector<IterationRecord>> range =
      store.HistoryRange(Id(1), 0, 10, RecordFields::kScalars);
  ASSERT_TRUE(range.ok()) << range.status();
  EXPECT_THAT(*range, SizeIs(2));
  absl::StatusOr<std::vector<std::string>> unfinished = store.UnfinishedJobIds();
  ASSERT_TRUE(unfinished.ok()) << unfinished.status();
  EXPECT_THAT(*unfinished, ElementsAre(Id(1)));
  release.Notify();
  writer.join();
  block = false;
  // Once committed, the reader sees the new snapshot.
  ExpectCommitted(store, Id(1), 5);
}

// ---------------------------------------------------------------- ids, delete, reopen, fork

TEST_F(JobStoreTest, IdsCarryTheStoresPrefixAndStoresDrawDifferentPrefixes) {
  std::unique_ptr<JobStore> store = Open();
  ASSERT_NE(store, nullptr);
  const std::string prefix = store->id_prefix();
  ASSERT_EQ(prefix.size(), 5u);
  absl::StatusOr<std::string> id = store->CreateJob(Spec("a"), "a", 1);
  ASSERT_TRUE(id.ok()) << id.status();
  EXPECT_EQ(*id, absl::StrCat("j-", prefix, "-1"));
  EXPECT_EQ(IdNumber(*id), 1);
  // Kept in the store: a reopen has the same prefix.
  store = Open();
  ASSERT_NE(store, nullptr);
  EXPECT_EQ(store->id_prefix(), prefix);
  // Separate stores draw their prefixes independently (2^25 of them: two
  // collide with probability 3e-8); 8 stores must all differ unless the
  // draw is broken (then they would all be equal).
  std::set<std::string> prefixes;
  for (int k = 0; k < 8; ++k) {
    absl::StatusOr<std::unique_ptr<JobStore>> other =
        OpenSqliteJobStore((dir_ / absl::StrCat("other", k, ".db")).string());
    ASSERT_TRUE(other.ok()) << other.status();
    prefixes.insert((*other)->id_prefix());
    absl::StatusOr<std::string> first = (*other)->CreateJob(Spec("a"), "a", 1);
    ASSERT_TRUE(first.ok()) << first.status();
    EXPECT_EQ(*first, absl::StrCat("j-", (*other)->id_prefix(), "-1"));
  }
  EXPECT_EQ(prefixes.size(), 8u);
}

TEST_F(JobStoreTest, DeleteRemovesAFinishedJobAndNothingElse) {
  std::unique_ptr<JobStore> store = Open();
  ASSERT_NE(store, nullptr);
  for (int k = 0; k < 3; ++k) ASSERT_TRUE(store->CreateJob(Spec("a"), "a", 1).ok());
  CommitRange(*store, Id(1), 0, 3);
  CommitRange(*store, Id(2), 0, 2);
  CommitRange(*store, Id(3), 0, 1);
  absl::StatusOr<StoredJob> kept_before = store->GetJob(Id(2));
  ASSERT_TRUE(kept_before.ok()) << kept_before.status();

  // Unfinished: refused, nothing removed.
  absl::Status running = store->DeleteJob(Id(1));
  EXPECT_THAT(running, StatusIs(absl::StatusCode::kFailedPrecondition));
  EXPECT_THAT(running.message(), HasSubstr("cancel it first"));
  ExpectCommitted(*store, Id(1), 3);

  for (int k : {1, 3}) {
    ASSERT_TRUE(
        store->SetState(Id(k), k == 1 ? JobState::kCancelled : JobState::kFailed, "", 5).ok());
    ASSERT_TRUE(store->DeleteJob(Id(k)).ok()) << k;
    EXPECT_THAT(store->GetJob(Id(k)).status(), StatusIs(absl::StatusCode::kNotFound));
    EXPECT_THAT(store->History(Id(k)).status(), StatusIs(absl::StatusCode::kNotFound));
    // Twice: NotFound the second time.
    EXPECT_THAT(store->DeleteJob(Id(k)), StatusIs(absl::StatusCode::kNotFound));
  }
  RawDb raw(path_);
  EXPECT_EQ(raw.QueryText("SELECT count(*) FROM iterations"), "2");
  EXPECT_EQ(raw.QueryText("SELECT count(*) FROM jobs"), "1");
  absl::StatusOr<StoredJob> kept = store->GetJob(Id(2));
  ASSERT_TRUE(kept.ok()) << kept.status();
  ExpectSameJob(*kept, *kept_before);
  ExpectCommitted(*store, Id(2), 2);
  // A deleted id is never handed out again.
  absl::StatusOr<std::string> next = store->CreateJob(Spec("a"), "a", 9);
  ASSERT_TRUE(next.ok()) << next.status();
  EXPECT_EQ(*next, Id(4));
  EXPECT_THAT(store->DeleteJob(Id(99)), StatusIs(absl::StatusCode::kNotFound));
}

TEST_F(JobStoreTest, ReopenMakesOnlyACancelledJobPendingAndKeepsItsIterations) {
  std::unique_ptr<JobStore> store = Open();
  ASSERT_NE(store, nullptr);
  for (int k = 0; k < 2; ++k) ASSERT_TRUE(store->CreateJob(Spec("a"), "a", 1).ok());
  CommitRange(*store, Id(1), 0, 3);
  EXPECT_THAT(store->Reopen(Id(1), 2), StatusIs(absl::StatusCode::kFailedPrecondition));
  ASSERT_TRUE(store->SetState(Id(1), JobState::kCancelled, "", 3).ok());
  ASSERT_TRUE(store->Reopen(Id(1), 4).ok());
  absl::StatusOr<StoredJob> job = store->GetJob(Id(1));
  ASSERT_TRUE(job.ok()) << job.status();
  EXPECT_EQ(job->state, JobState::kPending);
  EXPECT_EQ(job->updated_unix_ms, 4);
  ASSERT_TRUE(job->checkpoint.has_value());
  EXPECT_THAT(*job->checkpoint, Equals(State(2)));
  CommitRange(*store, Id(1), 3, 5);  // it continues where it was
  ExpectCommitted(*store, Id(1), 5);
  // Failed and succeeded jobs are not cancelled ones.
  ASSERT_TRUE(store->SetState(Id(2), JobState::kFailed, "x", 5).ok());
  absl::Status failed = store->Reopen(Id(2), 6);
  EXPECT_THAT(failed, StatusIs(absl::StatusCode::kFailedPrecondition));
  EXPECT_THAT(failed.message(), HasSubstr("only cancelled jobs"));
  EXPECT_THAT(store->Reopen(Id(9), 6), StatusIs(absl::StatusCode::kNotFound));
}

TEST_F(JobStoreTest, AForkContinuesItsParentsIterationNumbers) {
  std::unique_ptr<JobStore> store = Open();
  ASSERT_NE(store, nullptr);
  ASSERT_TRUE(store->CreateJob(Spec("a"), "parent", 1).ok());
  CommitRange(*store, Id(1), 0, 3);
  JobSpec spec = Spec("a");
  spec.iterations = 5;
  EXPECT_THAT(store->CreateFork(spec, "f", Id(1), State(-1), 2).status(),
              StatusIs(absl::StatusCode::kInvalidArgument));  // starts at 0
  EXPECT_THAT(store->CreateFork(spec, "f", Id(1), State(5), 2).status(),
              StatusIs(absl::StatusCode::kInvalidArgument));  // past iterations
  absl::StatusOr<std::string> fork = store->CreateFork(spec, "fork", Id(1), State(2), 7);
  ASSERT_TRUE(fork.ok()) << fork.status();
  EXPECT_EQ(*fork, Id(2));
  for (int reopen = 0; reopen < 2; ++reopen) {
    absl::StatusOr<StoredJob> job = store->GetJob(*fork);
    ASSERT_TRUE(job.ok()) << job.status();
    EXPECT_EQ(job->state, JobState::kPending);
    EXPECT_EQ(job->name, "fork");
    EXPECT_EQ(job->forked_from, Id(1));
    EXPECT_EQ(job->first_iteration, 3);
    EXPECT_EQ(job->iterations_done, 3);
    EXPECT_FALSE(job->latest.has_value());
    ASSERT_TRUE(job->checkpoint.has_value());
    EXPECT_THAT(*job->checkpoint, Equals(State(2)));
    absl::StatusOr<std::vector<IterationRecord>> history = store->History(*fork);
    ASSERT_TRUE(history.ok()) << history.status();
    EXPECT_THAT(*history, SizeIs(0));
    EXPECT_EQ(store->FirstIteration(*fork).value_or(-1), 3);
    store = Open();
    ASSERT_NE(store, nullptr);
  }
  // Its first commit is its parent's next iteration; 0 is out of order.
  EXPECT_THAT(store->CommitIteration(*fork, Record(0), State(0), 8),
              StatusIs(absl::StatusCode::kFailedPrecondition));
  CommitRange(*store, *fork, 3, 5);
  ExpectCommitted(*store, Id(1), 3);  // the parent is untouched
  absl::StatusOr<std::vector<IterationRecord>> history = store->History(*fork);
  ASSERT_TRUE(history.ok()) << history.status();
  EXPECT_THAT(*history, ElementsAre(Equals(Record(3)), Equals(Record(4))));
  absl::StatusOr<std::vector<IterationRecord>> range =
      store->HistoryRange(*fork, 0, 4, RecordFields::kAll);
  ASSERT_TRUE(range.ok()) << range.status();
  EXPECT_THAT(*range, ElementsAre(Equals(Record(3))));
  absl::StatusOr<StoredJob> job = store->GetJob(*fork);
  ASSERT_TRUE(job.ok()) << job.status();
  ASSERT_TRUE(job->latest.has_value());
  EXPECT_THAT(*job->latest, Equals(Record(4)));
  EXPECT_EQ(store->FirstIteration(Id(1)).value_or(-1), 0);
  EXPECT_THAT(store->FirstIteration(Id(9)).status(), StatusIs(absl::StatusCode::kNotFound));
  // Deleting the parent leaves the fork whole.
  ASSERT_TRUE(store->SetState(Id(1), JobState::kCancelled, "", 9).ok());
  ASSERT_TRUE(store->DeleteJob(Id(1)).ok());
  history = store->History(*fork);
  ASSERT_TRUE(history.ok()) << history.status();
  EXPECT_THAT(*history, ElementsAre(Equals(Record(3)), Equals(Record(4))));
}

// A store of schema version 2 (before prefixes and forks): migrated in
// place; its jobs keep their ids "j-<n>", new ones get the prefix and the
// next number.
TEST_F(JobStoreTest, Version2FileGetsAPrefixAndKeepsItsIds) {
  {
    std::unique_ptr<JobStore> store = Open();
    ASSERT_NE(store, nullptr);
    ASSERT_TRUE(store->CreateJob(Spec("a"), "a", 1).ok());
    CommitRange(*store, Id(1), 0, 2);
  }
  {
    // Make it a version-2 file: its old id, no prefix, no fork columns.
    RawDb raw(path_);
    raw.Exec(absl::StrCat("UPDATE jobs SET id = 'j-1' WHERE seq = 1; ",
                          "UPDATE iterations SET job_id = 'j-1'; ",
                          "DELETE FROM meta WHERE key = 'id_prefix'; ",
                          "ALTER TABLE jobs DROP COLUMN first_iteration; ",
                          "ALTER TABLE jobs DROP COLUMN forked_from; PRAGMA user_version=2;"));
  }
  prefix_.clear();
  std::unique_ptr<JobStore> store = Open();
  ASSERT_NE(store, nullptr);
  EXPECT_EQ(RawDb(path_).QueryText("PRAGMA user_version"), "3");
  EXPECT_EQ(store->id_prefix().size(), 5u);
  ExpectCommitted(*store, "j-1", 2);
  absl::StatusOr<std::string> next = store->CreateJob(Spec("b"), "b", 3);
  ASSERT_TRUE(next.ok()) << next.status();
  EXPECT_EQ(*next, absl::StrCat("j-", store->id_prefix(), "-2"));
  absl::StatusOr<std::vector<StoredJob>> jobs = store->ListJobs();
  ASSERT_TRUE(jobs.ok()) << jobs.status();
  ASSERT_THAT(*jobs, SizeIs(2));
  EXPECT_EQ((*jobs)[0].id, "j-1");
  EXPECT_EQ((*jobs)[0].first_iteration, 0);
  EXPECT_EQ((*jobs)[0].forked_from, "");
}

}  // namespace
}  // namespace rpgpe
