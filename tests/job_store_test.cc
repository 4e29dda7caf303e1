// Tests of SqliteJobStore beyond the JobStore contract (which
// tests/job_store_conformance_test.cc checks of it): durability across
// SIGKILL, the rows it writes (one per iteration, vectors apart), atomicity
// of failed writes inside SQLite, reads that do not wait for the writer,
// schema migrations, and rejection of files that are not rpgpe databases;
// and the contract's fenced error (StoreFencedError, IsStoreFenced).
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
#include "absl/strings/cord.h"
#include "absl/strings/escaping.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/synchronization/notification.h"
#include "gmock/gmock.h"
#include "google/protobuf/util/message_differencer.h"
#include "gtest/gtest.h"
#include "proto/convert.h"
#include "rpgpe/v1/rpgpe.pb.h"
#include "tests/support/job_store_testing.h"

namespace rpgpe {
namespace {

using ::testing::ElementsAre;
using ::testing::HasSubstr;
using ::testing::SizeIs;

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

TEST_F(JobStoreTest, AFileDeletedOrReplacedUnderTheStoreFencesEveryWrite) {
  // Issue 28: new jobs were acknowledged into a deleted file, and lost.
  for (const bool replace : {false, true}) {
    SCOPED_TRACE(replace ? "replaced" : "deleted");
    std::filesystem::remove(path_);
    std::unique_ptr<JobStore> store = Open();
    ASSERT_NE(store, nullptr);
    ASSERT_TRUE(store->CreateJob(Spec("a"), "a", 1).ok());
    EXPECT_TRUE(store->CheckFile().ok());
    std::filesystem::remove(path_);
    if (replace) std::ofstream(path_) << "another file";
    const absl::Status check = store->CheckFile();
    EXPECT_TRUE(IsStoreFenced(check)) << check;
    EXPECT_THAT(check.message(),
                HasSubstr(absl::StrCat("'", path_, "' was ", replace ? "replaced" : "deleted")));
    absl::StatusOr<std::string> created = store->CreateJob(Spec("b"), "b", 2);
    EXPECT_TRUE(IsStoreFenced(created.status())) << created.status();
    EXPECT_TRUE(IsStoreFenced(store->SetState(Id(1), JobState::kCancelled, "", 3)));
    // Sticky: a file put back at the path is not the one written to.
    std::filesystem::remove(path_);
    EXPECT_TRUE(IsStoreFenced(store->CheckFile()));
    store.reset();
    std::filesystem::remove(path_ + "-wal");
    std::filesystem::remove(path_ + "-shm");
  }
}

TEST_F(JobStoreTest, ADamagedFileIsRefusedAtOpenWithTheWayOut) {
  {
    std::unique_ptr<JobStore> store = Open();
    ASSERT_NE(store, nullptr);
    for (int j = 0; j < 40; ++j) {
      absl::StatusOr<std::string> id = store->CreateJob(Spec("job"), "job", 1);
      ASSERT_TRUE(id.ok()) << id.status();
      for (int i = 0; i < 20; ++i) {
        ASSERT_TRUE(store->CommitIteration(*id, Record(i), State(i), 10 + i).ok());
      }
    }
  }  // closed: the WAL checkpointed into the file
  ASSERT_TRUE(Open() != nullptr) << "an intact file opens";
  const auto size = std::filesystem::file_size(path_);
  ASSERT_GT(size, 64u * 1024) << "big enough to damage in the middle";
  {
    std::fstream file(path_, std::ios::binary | std::ios::in | std::ios::out);
    file.seekp(static_cast<std::streamoff>(size / 2));
    std::string garbage(8192, '\0');
    for (size_t k = 0; k < garbage.size(); ++k)
      garbage[k] = static_cast<char>((k * 7919 + 13) % 251);
    file.write(garbage.data(), static_cast<std::streamsize>(garbage.size()));
  }
  absl::StatusOr<std::unique_ptr<JobStore>> store = OpenSqliteJobStore(path_);
  ASSERT_FALSE(store.ok()) << "a damaged store must not start";
  EXPECT_THAT(store.status(), StatusIs(absl::StatusCode::kDataLoss));
  EXPECT_THAT(store.status().message(), HasSubstr("fails its integrity check"));
  EXPECT_THAT(store.status().message(), HasSubstr(".recover"));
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

TEST_F(JobStoreTest, AListingScansTheCheckpointAndResultBlobsAndRejectsWhatDoesNotParse) {
  std::unique_ptr<JobStore> store = Open();
  ASSERT_NE(store, nullptr);
  ASSERT_TRUE(store->CreateJob(Spec("a"), "a", 0).ok());
  CommitRange(*store, Id(1), 0, 2);
  RawDb raw(path_);
  auto set_checkpoint = [&](const std::string& bytes) {
    raw.Exec(absl::StrCat("UPDATE jobs SET checkpoint = x'", absl::BytesToHexString(bytes),
                          "' WHERE id = '", Id(1), "'"));
  };
  // The best's iteration and test return are read bit for bit; a best with
  // a negative iteration is not shown (GetJob rejects the whole checkpoint:
  // BestIterateFromProto).
  v1::TrainerState state;
  state.set_iteration(2);
  state.add_eta(0.5);
  state.add_tau(1.0);
  state.mutable_best()->set_iteration(1);
  state.mutable_best()->set_test_return(-3.25);
  state.mutable_best()->add_eta(0.5);
  set_checkpoint(state.SerializeAsString());
  absl::StatusOr<std::vector<JobSummary>> listed = store->ListJobSummaries();
  ASSERT_TRUE(listed.ok()) << listed.status();
  ASSERT_EQ(listed->size(), 1u);
  EXPECT_EQ((*listed)[0].best_test_return, -3.25);
  EXPECT_EQ((*listed)[0].best_iteration, 1);
  state.mutable_best()->set_iteration(-1);
  set_checkpoint(state.SerializeAsString());
  listed = store->ListJobSummaries();
  ASSERT_TRUE(listed.ok()) << listed.status();
  EXPECT_FALSE((*listed)[0].best_test_return.has_value());
  // Not a message; a best (field 11) claiming 100 bytes of which 2 follow.
  for (const std::string& bad : {std::string("\xff\xff\xff"), std::string("\x5a\x64\x08\x05")}) {
    SCOPED_TRACE(absl::BytesToHexString(bad));
    set_checkpoint(bad);
    listed = store->ListJobSummaries();
    EXPECT_THAT(listed.status(), StatusIs(absl::StatusCode::kDataLoss));
    EXPECT_THAT(listed.status().message(), HasSubstr(Id(1)));
    EXPECT_THAT(listed.status().message(), HasSubstr("jobs.checkpoint"));
    EXPECT_THAT(store->ListJobs().status(), StatusIs(absl::StatusCode::kDataLoss));
  }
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

// The group commit of GroupCommitAcrossJobsCommitsAll (conformance suite)
// writes one iterations row per iteration.
TEST_F(JobStoreTest, GroupCommitWritesOneRowPerIteration) {
  std::unique_ptr<JobStore> store = Open();
  ASSERT_NE(store, nullptr);
  for (int k = 0; k < 3; ++k) ASSERT_TRUE(store->CreateJob(Spec("a"), "a", 0).ok());
  CommitRange(*store, Id(2), 0, 2);
  ASSERT_TRUE(store->CommitIterations({}, 5).ok());  // empty: nothing written
  ASSERT_TRUE(
      store->CommitIterations({Batch(Id(1), 0, 3), Batch(Id(2), 2, 4), Batch(Id(3), 0, 1)}, 77)
          .ok());
  // Two batches of one job apply in order.
  ASSERT_TRUE(store->CommitIterations({Batch(Id(3), 1, 2), Batch(Id(3), 2, 5)}, 78).ok());
  EXPECT_EQ(RawDb(path_).QueryText("SELECT count(*) FROM iterations"), "12");
}

// The cases of the conformance suite's test of the same name (SetUpBadGroupCommits),
// with the row count.
TEST_F(JobStoreTest, GroupCommitWithOneBadBatchWritesNothing) {
  std::unique_ptr<JobStore> store = Open();
  ASSERT_NE(store, nullptr);
  const std::vector<BadGroupCommit> cases =
      SetUpBadGroupCommits(*store, [this](int n) { return Id(n); });
  absl::StatusOr<std::vector<StoredJob>> before = store->ListJobs();
  ASSERT_TRUE(before.ok()) << before.status();
  for (const BadGroupCommit& c : cases) {
    absl::Status s = store->CommitIterations(c.batches, 99);
    EXPECT_THAT(s, StatusIs(c.code)) << c.message;
    EXPECT_EQ(s.message(), c.message);
    absl::StatusOr<std::vector<StoredJob>> after = store->ListJobs();
    ASSERT_TRUE(after.ok()) << after.status();
    ASSERT_EQ(after->size(), before->size());
    for (size_t k = 0; k < before->size(); ++k) ExpectSameStoredJob((*after)[k], (*before)[k]);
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
    const IterationRecord record = i % 2 == 0 ? RecordWithDirection(i) : Scalars(i);
    ASSERT_TRUE(store->CommitIteration(*id, record, State(i), i).ok()) << i;
  }
  RawDb raw(path_);
  EXPECT_EQ(raw.QueryText("SELECT group_concat(iteration) FROM iterations WHERE vectors IS NULL"),
            "1,3");
  // What the reads return: RecordsKeepTheirVectorsOnlyWhereRecorded (conformance suite).

  raw.Exec("UPDATE iterations SET vectors = x'ffffff' WHERE iteration = 2");
  absl::StatusOr<std::vector<IterationRecord>> scalars =
      store->HistoryRange(*id, 0, 10, RecordFields::kScalars);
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
                              Hex(Wire(i == 1 ? Scalars(i) : RecordWithDirection(i))), ", ",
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
      EXPECT_THAT((*history)[i], Equals(i == 1 ? Scalars(i) : RecordWithDirection(i)))
          << id << " " << i;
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

// ---------------------------------------------------------------- ids, delete, version 2

// The ids' form and the prefix kept across reopen: IdsCarryTheStoresPrefix
// (conformance suite).
TEST_F(JobStoreTest, SeparateStoresDrawDifferentPrefixes) {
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

// What DeleteJob keeps and refuses: DeleteRemovesAFinishedJobAndNothingElse
// (conformance suite). Here: the rows it removes.
TEST_F(JobStoreTest, DeleteRemovesTheRowsOfTheJob) {
  std::unique_ptr<JobStore> store = Open();
  ASSERT_NE(store, nullptr);
  for (int k = 0; k < 3; ++k) ASSERT_TRUE(store->CreateJob(Spec("a"), "a", 1).ok());
  CommitRange(*store, Id(1), 0, 3);
  CommitRange(*store, Id(2), 0, 2);
  CommitRange(*store, Id(3), 0, 1);
  for (int k : {1, 3}) {
    ASSERT_TRUE(
        store->SetState(Id(k), k == 1 ? JobState::kCancelled : JobState::kFailed, "", 5).ok());
    ASSERT_TRUE(store->DeleteJob(Id(k)).ok()) << k;
  }
  RawDb raw(path_);
  EXPECT_EQ(raw.QueryText("SELECT count(*) FROM iterations"), "2");
  EXPECT_EQ(raw.QueryText("SELECT count(*) FROM jobs"), "1");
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

// ---------------------------------------------------------------- the fenced error (job_store.cc)

TEST(StoreFencedError, IsAFailedPreconditionToldApartFromTheOrdinaryOnes) {
  const absl::Status fenced = StoreFencedError("lease held by coordinator b since 12:00");
  EXPECT_EQ(fenced.code(), absl::StatusCode::kFailedPrecondition);
  EXPECT_EQ(fenced.message(), "lease held by coordinator b since 12:00");
  EXPECT_TRUE(IsStoreFenced(fenced));
  const absl::Status copy = fenced;  // NOLINT: a copy keeps the mark
  EXPECT_TRUE(IsStoreFenced(copy));
  absl::Status updated = absl::OkStatus();
  updated.Update(fenced);
  EXPECT_TRUE(IsStoreFenced(updated));
  EXPECT_FALSE(IsStoreFenced(absl::OkStatus()));
  EXPECT_FALSE(IsStoreFenced(absl::FailedPreconditionError("job j-1 is cancelled")));
  EXPECT_FALSE(IsStoreFenced(absl::UnavailableError("lease held by coordinator b")));
  // The mark with another code is not a fenced error.
  absl::Status other = absl::UnavailableError("x");
  other.SetPayload(kStoreFencedPayload, absl::Cord("fenced"));
  EXPECT_FALSE(IsStoreFenced(other));
}

}  // namespace
}  // namespace rpgpe
