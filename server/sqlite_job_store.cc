// SqliteJobStore: the JobStore (job_store.h) in one SQLite database,
// through the SQLite C API. The schema, its invariants and migrations:
// sqlite_schema.h; how rows hold the domain values: sqlite_job_rows.h; the
// statement helper: sqlite_statement.h.
//
// Concurrency: a writer connection, every use of it (and of its cached
// prepared statements) under its mutex. Writes use BEGIN IMMEDIATE so
// another process that opened the same file waits (busy_timeout) instead of
// failing mid-way. On a file database the reads use a second connection,
// opened SQLITE_OPEN_READONLY, with its own mutex and statement cache: in
// WAL mode a reader sees the last committed snapshot and never waits for
// the writer's open transaction or its fsync. An in-memory database has one
// connection, shared by reads and writes.

#include <sqlite3.h>
#include <sys/stat.h>

#include <algorithm>
#include <cstdint>
#include <limits>
#include <memory>
#include <string>
#include <utility>
#include <vector>

#include "absl/base/thread_annotations.h"
#include "absl/functional/function_ref.h"
#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"
#include "absl/synchronization/mutex.h"
#include "proto/convert.h"
#include "rpgpe/v1/rpgpe.pb.h"
#include "server/job_store.h"
#include "server/sqlite_job_rows.h"
#include "server/sqlite_schema.h"
#include "server/sqlite_statement.h"
#include "service/job.h"

namespace rpgpe {
namespace {

class SqliteJobStore final : public JobStore {
 public:
  // Takes ownership of `db` (closed by the destructor, also on failure).
  SqliteJobStore(std::string path, sqlite3* db, SqliteJobStoreOptions options)
      : path_(std::move(path)),
        options_(std::move(options)),
        writer_(std::make_unique<SqliteConnection>(db, &path_)),
        reader_(writer_.get()) {}
  ~SqliteJobStore() override {
    // The reader first: the writer's close, as the last connection, checkpoints the WAL.
    reader_owned_.reset();
    writer_.reset();
  }

  // Sets the writer and its file up (SetUpSqliteSchema) and opens the
  // read-only reader of a file database.
  absl::Status Init() {
    {
      SqliteConnection& c = *writer_;
      absl::MutexLock lock(&c.mu);
      sqlite3_busy_timeout(c.db(), kSqliteBusyTimeoutMs);
      absl::StatusOr<std::string> prefix = SetUpSqliteSchema(c);
      if (!prefix.ok()) return prefix.status();
      id_prefix_ = *std::move(prefix);
      const char* file = sqlite3_db_filename(c.db(), "main");
      if (file == nullptr || file[0] == '\0') return absl::OkStatus();  // in memory: one connection
      if (absl::Status s = QuickCheck(c); !s.ok()) return s;
      struct stat st;
      if (::stat(path_.c_str(), &st) != 0) {
        return absl::UnavailableError(absl::StrCat("job store '", path_, "': cannot stat it"));
      }
      file_device_ = st.st_dev;
      file_inode_ = st.st_ino;
      watch_file_ = true;
    }
    sqlite3* ro = nullptr;
    const int rc = sqlite3_open_v2(
        path_.c_str(), &ro, SQLITE_OPEN_READONLY | SQLITE_OPEN_NOMUTEX | SQLITE_OPEN_EXRESCODE,
        nullptr);
    if (rc != SQLITE_OK) {
      absl::Status error = SqliteError(ro, rc, path_, "opening the read-only connection");
      sqlite3_close_v2(ro);
      return error;
    }
    reader_owned_ = std::make_unique<SqliteConnection>(ro, &path_);
    reader_ = reader_owned_.get();
    absl::MutexLock lock(&reader_->mu);
    sqlite3_busy_timeout(reader_->db(), kSqliteBusyTimeoutMs);
    return absl::OkStatus();
  }

  const std::string& id_prefix() const override { return id_prefix_; }

  absl::Status CheckFile() override {
    if (!watch_file_) return absl::OkStatus();
    absl::MutexLock lock(&file_mu_);
    if (!file_gone_.ok()) return file_gone_;
    struct stat st;
    const bool present = ::stat(path_.c_str(), &st) == 0;
    if (present && st.st_dev == file_device_ && st.st_ino == file_inode_) return absl::OkStatus();
    file_gone_ = StoreFencedError(absl::StrCat(
        "the job store file '", path_, "' was ", present ? "replaced" : "deleted",
        " under the running coordinator: nothing more can be stored (what was committed before "
        "is in the file as it was opened, gone with it if it was deleted); restart the "
        "coordinator on the right file"));
    return file_gone_;
  }

  absl::StatusOr<std::string> CreateJob(const JobSpec& spec, const std::string& name,
                                        int64_t now_unix_ms) override {
    return InsertJob(spec, name, nullptr, "", now_unix_ms);
  }

  absl::StatusOr<std::string> CreateFork(const JobSpec& spec, const std::string& name,
                                         const std::string& parent_id, const TrainerState& start,
                                         int64_t now_unix_ms) override {
    if (parent_id.empty()) return absl::InvalidArgumentError("CreateFork: parent_id: required");
    if (start.iteration < 1 || start.iteration > spec.iterations) {
      return absl::InvalidArgumentError(
          absl::StrCat("CreateFork: the start state continues at iteration ", start.iteration,
                       "; it must be in [1, iterations] = [1, ", spec.iterations, "]"));
    }
    return InsertJob(spec, name, &start, parent_id, now_unix_ms);
  }

  absl::Status DeleteJob(const std::string& id) override {
    return WriteJob(
        id,
        [&](const JobHeader& header) -> absl::Status {
          if (IsFinal(header.state)) return absl::OkStatus();
          return absl::FailedPreconditionError(
              absl::StrCat("job ", id, " is ", JobStateName(header.state),
                           "; only finished jobs (succeeded, failed, cancelled) can be deleted: "
                           "cancel it first"));
        },
        [&](SqliteConnection& c) ABSL_EXCLUSIVE_LOCKS_REQUIRED(c.mu) {
          if (absl::Status s = c.Run("DELETE FROM iterations WHERE job_id = ?", id); !s.ok()) {
            return s;
          }
          return c.RunOneChange(JobWhat(id), "DELETE FROM jobs WHERE id = ?", id);
        });
  }

  absl::Status Reopen(const std::string& id, int64_t now_unix_ms) override {
    return UpdateJob(
        id,
        [&](const JobHeader& header) -> absl::Status {
          if (header.state == JobState::kCancelled) return absl::OkStatus();
          return absl::FailedPreconditionError(
              absl::StrCat("job ", id, " is ", JobStateName(header.state),
                           "; only cancelled jobs can be resumed"));
        },
        "UPDATE jobs SET state = ?, error = '', updated_ms = ? WHERE id = ?",
        static_cast<int64_t>(JobState::kPending), now_unix_ms, id);
  }

  absl::Status BindSpec(const std::string& id, const JobSpec& spec, const std::string& name,
                        int64_t now_unix_ms) override {
    std::string spec_blob;
    if (!JobSpecToProto(spec, name).SerializeToString(&spec_blob)) {
      return absl::InvalidArgumentError(absl::StrCat("job ", id, ": the spec does not serialize"));
    }
    return UpdateJob(
        id,
        [&](const JobHeader& header) -> absl::Status {
          if (!IsFinal(header.state) && header.iterations_done == 0) return absl::OkStatus();
          return absl::FailedPreconditionError(
              absl::StrCat("job ", id, " is ", JobStateName(header.state), " with ",
                           header.iterations_done, " iterations; its spec can no longer change"));
        },
        "UPDATE jobs SET spec = ?, updated_ms = ? WHERE id = ?", Blob(spec_blob), now_unix_ms, id);
  }

  absl::Status CommitIteration(const std::string& id, const IterationRecord& record,
                               const TrainerState& next, int64_t now_unix_ms) override {
    std::vector<IterationBatch> batches(1);
    batches[0].job_id = id;
    batches[0].records.push_back(record);
    batches[0].next = next;
    return CommitIterations(batches, now_unix_ms);
  }

  absl::Status CommitIterations(const std::vector<IterationBatch>& batches,
                                int64_t now_unix_ms) override {
    if (batches.empty()) return absl::OkStatus();
    // Everything that needs no database is checked and encoded before the
    // write lock is taken.
    absl::StatusOr<std::vector<EncodedBatch>> encoded = EncodeBatches(batches);
    if (!encoded.ok()) return encoded.status();
    SqliteConnection& c = *writer_;
    absl::MutexLock lock(&c.mu);
    if (absl::Status s = BeginWrite(c); !s.ok()) return s;
    SqliteTransaction txn(c.db());
    for (const EncodedBatch& batch : *encoded) {
      if (absl::Status s = WriteBatch(c, batch, now_unix_ms); !s.ok()) return s;
    }
    if (options_.inside_write_for_testing) options_.inside_write_for_testing();
    return c.Commit(txn);
  }

  absl::Status SetState(const std::string& id, JobState state, const std::string& error,
                        int64_t now_unix_ms) override {
    if (static_cast<int>(state) < static_cast<int>(JobState::kPending) ||
        static_cast<int>(state) > static_cast<int>(JobState::kCancelled)) {
      return absl::InvalidArgumentError(
          absl::StrCat("job ", id, ": invalid job state ", static_cast<int>(state)));
    }
    if (state == JobState::kSucceeded) {
      // A succeeded job always has a result: Finish stores both together.
      return absl::InvalidArgumentError(
          absl::StrCat("job ", id, ": SetState cannot set SUCCEEDED; use Finish"));
    }
    return UpdateJob(
        id,
        [&](const JobHeader& header) -> absl::Status {
          if (!IsFinal(header.state)) return absl::OkStatus();
          return absl::FailedPreconditionError(
              absl::StrCat("job ", id, " is already ", JobStateName(header.state),
                           "; cannot change its state to ", JobStateName(state)));
        },
        "UPDATE jobs SET state = ?, error = ?, updated_ms = ? WHERE id = ?",
        static_cast<int64_t>(state), error, now_unix_ms, id);
  }

  absl::Status Finish(const std::string& id, const TrainingResult& result,
                      int64_t now_unix_ms) override {
    std::string result_blob;
    if (!TrainingResultToProto(result).SerializeToString(&result_blob)) {
      return absl::InvalidArgumentError(absl::StrCat("job ", id, ": result does not serialize"));
    }
    return UpdateJob(
        id,
        [&](const JobHeader& header) -> absl::Status {
          if (!IsFinal(header.state)) return absl::OkStatus();
          return absl::FailedPreconditionError(absl::StrCat(
              "job ", id, " is already ", JobStateName(header.state), "; cannot finish it"));
        },
        "UPDATE jobs SET state = ?, error = '', result = ?, updated_ms = ? WHERE id = ?",
        static_cast<int64_t>(JobState::kSucceeded), Blob(result_blob), now_unix_ms, id);
  }

  absl::StatusOr<StoredJob> GetJob(const std::string& id) override {
    SqliteConnection& c = *reader_;
    absl::MutexLock lock(&c.mu);
    absl::StatusOr<SqliteStatement> stmt =
        c.Query(absl::StrCat(kSelectJobs, " WHERE j.id = ?"), id);
    if (!stmt.ok()) return stmt.status();
    absl::StatusOr<bool> row = stmt->Step();
    if (!row.ok()) return row.status();
    if (!*row) return JobNotFoundError(id);
    return ReadJob(*stmt);
  }

  absl::StatusOr<std::vector<StoredJob>> ListJobs() override {
    return ReadEveryJob<StoredJob>(kSelectJobs, ReadJob);
  }

  absl::StatusOr<std::vector<JobSummary>> ListJobSummaries() override {
    return ReadEveryJob<JobSummary>(kSelectJobSummaries, ReadJobSummary);
  }

  absl::StatusOr<std::vector<IterationRecord>> History(const std::string& id) override {
    return ReadHistory(id, 0, std::numeric_limits<int64_t>::max(), RecordFields::kAll,
                       /*whole=*/true);
  }

  absl::StatusOr<std::vector<IterationRecord>> HistoryRange(const std::string& id, int64_t from,
                                                            int64_t to,
                                                            RecordFields fields) override {
    return ReadHistory(id, from, to, fields, /*whole=*/false);
  }

  absl::StatusOr<int64_t> FirstIteration(const std::string& id) override {
    SqliteConnection& c = *reader_;
    absl::MutexLock lock(&c.mu);
    absl::StatusOr<JobHeader> header = LoadHeader(c, id);
    if (!header.ok()) return header.status();
    return header->first_iteration;
  }

  absl::StatusOr<std::vector<std::string>> UnfinishedJobIds() override {
    SqliteConnection& c = *reader_;
    absl::MutexLock lock(&c.mu);
    absl::StatusOr<SqliteStatement> stmt = c.Prepare(absl::StrCat(
        "SELECT id FROM jobs WHERE state NOT IN (", static_cast<int>(JobState::kSucceeded), ", ",
        static_cast<int>(JobState::kFailed), ", ", static_cast<int>(JobState::kCancelled),
        ") ORDER BY seq"));
    if (!stmt.ok()) return stmt.status();
    std::vector<std::string> ids;
    if (absl::Status s = stmt->ForEachRow([&]() -> absl::Status {
          ids.push_back(stmt->Text(0));
          return absl::OkStatus();
        });
        !s.ok()) {
      return s;
    }
    return ids;
  }

 private:
  static std::string JobWhat(const std::string& id) { return absl::StrCat("job ", id); }

  // Every row of `select` (a job SELECT), in creation order, read by `read`
  // (StatusOr<T>(const SqliteStatement&)) on the reader connection; the
  // first row's error stops it.
  template <typename T, typename ReadFn>
  absl::StatusOr<std::vector<T>> ReadEveryJob(const char* select, ReadFn read) {
    SqliteConnection& c = *reader_;
    absl::MutexLock lock(&c.mu);
    absl::StatusOr<SqliteStatement> stmt = c.Prepare(absl::StrCat(select, " ORDER BY j.seq"));
    if (!stmt.ok()) return stmt.status();
    std::vector<T> jobs;
    if (absl::Status s = stmt->ForEachRow([&]() -> absl::Status {
          absl::StatusOr<T> job = read(*stmt);
          if (!job.ok()) return job.status();
          jobs.push_back(*std::move(job));
          return absl::OkStatus();
        });
        !s.ok()) {
      return s;
    }
    return jobs;
  }

  // BEGIN IMMEDIATE, once CheckFile says the file is still the one opened.
  absl::Status BeginWrite(SqliteConnection& c) ABSL_EXCLUSIVE_LOCKS_REQUIRED(c.mu) {
    if (absl::Status s = CheckFile(); !s.ok()) return s;
    return c.Exec("BEGIN IMMEDIATE");
  }

  // PRAGMA quick_check (every page and index entry well formed, in O(size));
  // DataLoss naming the file, the first problems it found and the way out.
  absl::Status QuickCheck(SqliteConnection& c) ABSL_EXCLUSIVE_LOCKS_REQUIRED(c.mu) {
    sqlite3_stmt* raw = nullptr;
    int rc = sqlite3_prepare_v2(c.db(), "PRAGMA quick_check(3)", -1, &raw, nullptr);
    std::vector<std::string> problems;
    if (rc == SQLITE_OK) {
      while ((rc = sqlite3_step(raw)) == SQLITE_ROW) {
        const unsigned char* text = sqlite3_column_text(raw, 0);
        problems.push_back(text != nullptr ? reinterpret_cast<const char*>(text) : "");
      }
    }
    sqlite3_finalize(raw);
    if (rc != SQLITE_DONE || problems.empty() || problems[0] != "ok") {
      if (rc != SQLITE_DONE) problems.push_back(sqlite3_errstr(rc));
      return absl::DataLossError(absl::StrCat(
          "job store '", path_,
          "' fails its integrity check (PRAGMA quick_check: ", absl::StrJoin(problems, "; "),
          "): the coordinator does not start on a damaged store. Restore it from a backup, "
          "or salvage what is readable into a new file (sqlite3 '",
          path_,
          "' .recover | sqlite3 NEW.db) and start the coordinator on that (--db NEW.db); "
          "docs/reliability.md section 5"));
    }
    return absl::OkStatus();
  }

  // One transaction on `c`, begun with `begin` ("BEGIN" to read, "BEGIN
  // IMMEDIATE" to write) under c.mu: loads job `id`'s header (NotFound when
  // there is none), runs `body` on it and commits when it returns OK (rolls
  // back and returns its status otherwise).
  static absl::Status InJobTransaction(SqliteConnection& c, const char* begin,
                                       const std::string& id,
                                       absl::FunctionRef<absl::Status(const JobHeader&)> body) {
    absl::MutexLock lock(&c.mu);
    if (absl::Status s = c.Exec(begin); !s.ok()) return s;
    SqliteTransaction txn(c.db());
    absl::StatusOr<JobHeader> header = LoadHeader(c, id);
    if (!header.ok()) return header.status();
    if (absl::Status s = body(*header); !s.ok()) return s;
    return c.Commit(txn);
  }

  // One write transaction on job `id`: loads its header (NotFound when
  // there is none), lets `check` refuse the write (its status is returned,
  // nothing written), runs `write` and commits.
  absl::Status WriteJob(const std::string& id,
                        absl::FunctionRef<absl::Status(const JobHeader&)> check,
                        absl::FunctionRef<absl::Status(SqliteConnection&)> write) {
    if (absl::Status s = CheckFile(); !s.ok()) return s;
    SqliteConnection& c = *writer_;
    return InJobTransaction(c, "BEGIN IMMEDIATE", id,
                            [&](const JobHeader& header) ABSL_EXCLUSIVE_LOCKS_REQUIRED(c.mu) {
                              if (absl::Status s = check(header); !s.ok()) return s;
                              return write(c);
                            });
  }

  // WriteJob whose write is the update `sql` of the job's row, with `args`.
  template <typename... Args>
  absl::Status UpdateJob(const std::string& id,
                         absl::FunctionRef<absl::Status(const JobHeader&)> check,
                         const std::string& sql, const Args&... args) {
    return WriteJob(id, check, [&](SqliteConnection& c) ABSL_EXCLUSIVE_LOCKS_REQUIRED(c.mu) {
      return c.RunOneChange(JobWhat(id), sql, args...);
    });
  }

  // One job's part of a group commit, inside its write transaction: the
  // job's preconditions (not final, no gap or duplicate), its records and
  // its checkpoint.
  absl::Status WriteBatch(SqliteConnection& c, const EncodedBatch& batch, int64_t now_unix_ms)
      ABSL_EXCLUSIVE_LOCKS_REQUIRED(c.mu) {
    const std::string& id = *batch.job_id;
    absl::StatusOr<JobHeader> header = LoadHeader(c, id);
    if (!header.ok()) return header.status();
    if (IsFinal(header->state)) {
      return absl::FailedPreconditionError(
          absl::StrCat("job ", id, " is ", JobStateName(header->state),
                       "; cannot commit iteration ", batch.records.front().iteration));
    }
    int64_t expected = header->iterations_done;
    for (const EncodedRecord& record : batch.records) {
      if (record.iteration != expected) {
        return absl::FailedPreconditionError(
            absl::StrCat("job ", id, ": iteration ", record.iteration,
                         " committed out of order, expected ", expected));
      }
      if (absl::Status s =
              c.Run("INSERT INTO iterations(job_id, iteration, record, vectors) VALUES(?, ?, ?, ?)",
                    id, record.iteration, Blob(record.record), BlobOrNull(record.vectors));
          !s.ok()) {
        return s;
      }
      ++expected;
    }
    return c.RunOneChange(JobWhat(id),
                          "UPDATE jobs SET checkpoint = ?, iterations_done = ?, updated_ms = ? "
                          "WHERE id = ? AND iterations_done = ?",
                          Blob(batch.next), expected, now_unix_ms, id, header->iterations_done);
  }

  // Stores a new PENDING job: a fresh one (start null) or a fork that
  // continues at start->iteration from *start (its checkpoint), with the
  // next sequence number and the store's prefix.
  absl::StatusOr<std::string> InsertJob(const JobSpec& spec, const std::string& name,
                                        const TrainerState* start, const std::string& parent_id,
                                        int64_t now_unix_ms) {
    std::string spec_blob, start_blob;
    if (!JobSpecToProto(spec, name).SerializeToString(&spec_blob)) {
      return absl::InvalidArgumentError("CreateJob: the job spec does not serialize");
    }
    if (start != nullptr && !TrainerStateToProto(*start).SerializeToString(&start_blob)) {
      return absl::InvalidArgumentError("CreateFork: the start state does not serialize");
    }
    SqliteConnection& c = *writer_;
    absl::MutexLock lock(&c.mu);
    if (absl::Status s = BeginWrite(c); !s.ok()) return s;
    SqliteTransaction txn(c.db());
    int64_t seq = 0;
    {
      absl::StatusOr<SqliteStatement> stmt =
          c.Prepare("SELECT value FROM meta WHERE key = 'next_job_seq'");
      if (!stmt.ok()) return stmt.status();
      absl::StatusOr<bool> row = stmt->Step();
      if (!row.ok()) return row.status();
      if (!*row) {
        return absl::DataLossError(
            absl::StrCat("job store '", path_, "': meta.next_job_seq is missing"));
      }
      seq = stmt->Int64(0);
    }
    if (absl::Status s = c.Run("UPDATE meta SET value = ? WHERE key = 'next_job_seq'", seq + 1);
        !s.ok()) {
      return s;
    }
    const std::string id = absl::StrCat("j-", id_prefix_, "-", seq);
    const int64_t first = start != nullptr ? start->iteration : 0;
    if (absl::Status s = c.Run(
            "INSERT INTO jobs(id, seq, spec, state, error, iterations_done, checkpoint, result, "
            "created_ms, updated_ms, first_iteration, forked_from) "
            "VALUES(?, ?, ?, ?, '', ?, ?, NULL, ?, ?, ?, ?)",
            id, seq, Blob(spec_blob), static_cast<int64_t>(JobState::kPending), first,
            start != nullptr ? Blob(start_blob) : SqliteBlob{}, now_unix_ms, now_unix_ms, first,
            parent_id);
        !s.ok()) {
      return s;
    }
    if (absl::Status s = c.Commit(txn); !s.ok()) return s;
    return id;
  }

  // Iterations [from, to) of job `id` in one read transaction, so the
  // existence check and the rows are one snapshot. Rows must be consecutive
  // from max(from, first_iteration); with `whole`, they must also number
  // iterations_done - first_iteration. kScalars selects the record column
  // only.
  absl::StatusOr<std::vector<IterationRecord>> ReadHistory(const std::string& id, int64_t from,
                                                           int64_t to, RecordFields fields,
                                                           bool whole) {
    std::vector<IterationRecord> records;
    SqliteConnection& c = *reader_;
    if (absl::Status s =
            InJobTransaction(c, "BEGIN", id,
                             [&](const JobHeader& header) ABSL_EXCLUSIVE_LOCKS_REQUIRED(c.mu) {
                               return ReadRows(c, header, id, from, to, fields, whole, &records);
                             });
        !s.ok()) {
      return s;
    }
    return records;
  }

  // ReadHistory's rows, inside its transaction: appends them to *records.
  static absl::Status ReadRows(SqliteConnection& c, const JobHeader& header, const std::string& id,
                               int64_t from, int64_t to, RecordFields fields, bool whole,
                               std::vector<IterationRecord>* records)
      ABSL_EXCLUSIVE_LOCKS_REQUIRED(c.mu) {
    const bool vectors = fields == RecordFields::kAll;
    absl::StatusOr<SqliteStatement> stmt = c.Query(
        absl::StrCat("SELECT iteration, record", vectors ? ", vectors" : "",
                     " FROM iterations WHERE job_id = ? AND iteration >= ? AND iteration < ? "
                     "ORDER BY iteration"),
        id, from, to);
    if (!stmt.ok()) return stmt.status();
    int64_t expected = std::max<int64_t>(from, header.first_iteration);
    if (absl::Status s = stmt->ForEachRow([&]() -> absl::Status {
          const int64_t iteration = stmt->Int64(0);
          absl::StatusOr<v1::IterationRecord> record =
              ReadRecord(*stmt, 1, vectors ? 2 : -1, id, iteration);
          if (!record.ok()) return record.status();
          if (iteration != expected || record->iteration() != iteration) {
            return absl::DataLossError(absl::StrCat(
                "job ", id, ": iteration row ", iteration, " (record says ", record->iteration(),
                ") found where iteration ", expected, " was expected"));
          }
          records->push_back(IterationRecordFromProto(*record));
          ++expected;
          return absl::OkStatus();
        });
        !s.ok()) {
      return s;
    }
    if (whole &&
        static_cast<int64_t>(records->size()) != header.iterations_done - header.first_iteration) {
      return absl::DataLossError(
          absl::StrCat("job ", id, ": ", records->size(), " iteration rows but iterations_done is ",
                       header.iterations_done, " and first_iteration ", header.first_iteration));
    }
    return absl::OkStatus();
  }

  const std::string path_;
  const SqliteJobStoreOptions options_;
  std::string id_prefix_;  // set by Init, then constant
  std::unique_ptr<SqliteConnection> writer_;
  std::unique_ptr<SqliteConnection> reader_owned_;  // null for an in-memory database
  SqliteConnection* reader_;                        // reader_owned_, or writer_ in memory
  // The file as opened (CheckFile); watch_file_ is false in memory.
  bool watch_file_ = false;
  dev_t file_device_ = 0;
  ino_t file_inode_ = 0;
  absl::Mutex file_mu_;
  absl::Status file_gone_ ABSL_GUARDED_BY(file_mu_);  // sticky once the file is gone
};

}  // namespace

absl::StatusOr<std::unique_ptr<JobStore>> OpenSqliteJobStore(const std::string& path,
                                                             SqliteJobStoreOptions options) {
  sqlite3* db = nullptr;
  const int rc = sqlite3_open_v2(
      path.c_str(), &db,
      SQLITE_OPEN_READWRITE | SQLITE_OPEN_CREATE | SQLITE_OPEN_NOMUTEX | SQLITE_OPEN_EXRESCODE,
      nullptr);
  if (rc != SQLITE_OK) {
    absl::Status error = absl::UnavailableError(absl::StrCat(
        "cannot open job store '", path, "': ",
        db != nullptr ? sqlite3_errmsg(db) : sqlite3_errstr(rc), " (sqlite error ", rc, ")"));
    sqlite3_close_v2(db);
    return error;
  }
  if (sqlite3_db_readonly(db, "main") == 1) {
    sqlite3_close_v2(db);
    return absl::FailedPreconditionError(absl::StrCat(
        "job store '", path,
        "' is read-only (file or directory permissions, or a read-only mount): the coordinator "
        "writes every iteration there"));
  }
  auto store = std::make_unique<SqliteJobStore>(path, db, std::move(options));
  if (absl::Status s = store->Init(); !s.ok()) return s;
  return store;
}

}  // namespace rpgpe
