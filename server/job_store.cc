// SqliteJobStore: the JobStore in one SQLite database, through the SQLite C
// API.
//
// Schema (version kSchemaVersion, marked by PRAGMA application_id and
// PRAGMA user_version):
//   meta(key TEXT PK, value INTEGER)      "next_job_seq": the next job number
//   jobs(id TEXT PK, seq INTEGER UNIQUE, spec BLOB, state INTEGER, error TEXT,
//        iterations_done INTEGER, checkpoint BLOB NULL, result BLOB NULL,
//        created_ms INTEGER, updated_ms INTEGER)
//   iterations(job_id TEXT -> jobs.id, iteration INTEGER, record BLOB,
//              state BLOB, PRIMARY KEY(job_id, iteration))
// BLOB columns hold serialized rpgpe.v1 messages, the store's private
// encoding of the domain types it is given (proto/convert.h): spec: JobSpec
// (resolved, every field set; its name field holds the job's name),
// checkpoint and iterations.state: TrainerState, result: JobResult, record:
// IterationRecord. state holds the JobState's value.
//
// Invariants kept by every write (each write is one transaction):
//   * iterations holds exactly the rows 0..iterations_done-1 of a job;
//   * checkpoint is NULL iff iterations_done == 0, and otherwise equals the
//     state column of row iterations_done-1;
//   * result is non-NULL iff state == SUCCEEDED;
//   * meta.next_job_seq is greater than every jobs.seq ever handed out, so an
//     id is never reused (also across restarts).
//
// Concurrency: one connection, every use of it (and of the cached prepared
// statements) under mu_. Writes use BEGIN IMMEDIATE so another process that
// opened the same file waits (busy_timeout) instead of failing mid-way.

#include "server/job_store.h"

#include <sqlite3.h>

#include <algorithm>
#include <cstdint>
#include <limits>
#include <memory>
#include <string>
#include <unordered_map>
#include <utility>
#include <vector>

#include "absl/base/thread_annotations.h"
#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/string_view.h"
#include "absl/strings/strip.h"
#include "absl/synchronization/mutex.h"
#include "common/names.h"
#include "proto/convert.h"
#include "rpgpe/v1/rpgpe.pb.h"

namespace rpgpe {
namespace {

// "RPGE": marks a database created by this store.
constexpr int32_t kApplicationId = 0x52504745;
constexpr int64_t kSchemaVersion = 1;
// How long a statement waits for another connection's lock before failing
// with SQLITE_BUSY (reported as Unavailable).
constexpr int kBusyTimeoutMs = 10000;

constexpr const char* kSchema = R"sql(
CREATE TABLE meta(
  key TEXT PRIMARY KEY NOT NULL,
  value INTEGER NOT NULL
);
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
INSERT INTO meta(key, value) VALUES('next_job_seq', 1);
)sql";

// Columns of a job row as GetJob and ListJobs read them; the last one is the
// record of the job's last committed iteration (NULL before the first).
constexpr const char* kSelectJobs =
    "SELECT j.id, j.spec, j.state, j.error, j.iterations_done, j.checkpoint, j.result, "
    "j.created_ms, j.updated_ms, i.record "
    "FROM jobs AS j LEFT JOIN iterations AS i "
    "ON i.job_id = j.id AND i.iteration = j.iterations_done - 1";

absl::Status NotFound(const std::string& id) {
  return absl::NotFoundError(absl::StrCat("job '", id, "' not found"));
}

// Maps an SQLite result code to a status code: damaged or foreign files are
// DataLoss, conditions that may pass (locks, I/O, full disk, permissions) are
// Unavailable, everything else (constraint violations, misuse) Internal.
absl::StatusCode CodeFor(int rc) {
  switch (rc & 0xff) {
    case SQLITE_CORRUPT:
    case SQLITE_NOTADB:
      return absl::StatusCode::kDataLoss;
    case SQLITE_BUSY:
    case SQLITE_LOCKED:
    case SQLITE_IOERR:
    case SQLITE_FULL:
    case SQLITE_CANTOPEN:
    case SQLITE_PROTOCOL:
    case SQLITE_READONLY:
    case SQLITE_PERM:
    case SQLITE_NOLFS:
      return absl::StatusCode::kUnavailable;
    case SQLITE_NOMEM:
      return absl::StatusCode::kResourceExhausted;
    default:
      return absl::StatusCode::kInternal;
  }
}

// "job store '<path>': <what>: <sqlite message> (sqlite error <rc>)". `db`
// may be null; then only the generic text of `rc` is used.
absl::Status SqliteError(sqlite3* db, int rc, const std::string& path, absl::string_view what) {
  const char* msg = db != nullptr ? sqlite3_errmsg(db) : sqlite3_errstr(rc);
  return absl::Status(CodeFor(rc), absl::StrCat("job store '", path, "': ", what, ": ", msg,
                                                " (sqlite error ", rc, ")"));
}

// Parses a BLOB column into `msg`; DataLoss naming the job and the column
// when it does not parse.
absl::Status ParseBlob(sqlite3_stmt* stmt, int col, const std::string& job_id,
                       absl::string_view column, google::protobuf::Message* msg) {
  const void* data = sqlite3_column_blob(stmt, col);
  const int size = sqlite3_column_bytes(stmt, col);
  if (sqlite3_column_type(stmt, col) != SQLITE_BLOB ||
      !msg->ParseFromArray(size > 0 ? data : "", size)) {
    return absl::DataLossError(absl::StrCat("job ", job_id, ": column ", column,
                                            " does not hold a valid ", msg->GetTypeName()));
  }
  return absl::OkStatus();
}

// A cached prepared statement in use: resets it and clears its bindings when
// it goes out of scope, so the next user starts clean. A bind failure is
// remembered and reported by the next Step(), so binds need no checks of
// their own.
class Stmt {
 public:
  Stmt(sqlite3* db, sqlite3_stmt* stmt, const std::string* path)
      : db_(db), stmt_(stmt), path_(path) {}
  Stmt(Stmt&& other) noexcept
      : db_(other.db_),
        stmt_(std::exchange(other.stmt_, nullptr)),
        path_(other.path_),
        bind_rc_(other.bind_rc_) {}
  Stmt(const Stmt&) = delete;
  Stmt& operator=(const Stmt&) = delete;
  Stmt& operator=(Stmt&&) = delete;
  ~Stmt() {
    if (stmt_ != nullptr) {
      sqlite3_reset(stmt_);
      sqlite3_clear_bindings(stmt_);
    }
  }

  // Parameter indices are 1-based, as in SQLite.
  void BindInt64(int i, int64_t v) { Check(sqlite3_bind_int64(stmt_, i, v)); }
  void BindText(int i, const std::string& v) {
    Check(sqlite3_bind_text(stmt_, i, v.data(), static_cast<int>(v.size()), SQLITE_TRANSIENT));
  }
  // Always a BLOB, also when `v` is empty (an empty message is not NULL).
  void BindBlob(int i, const std::string& v) {
    Check(v.empty() ? sqlite3_bind_zeroblob(stmt_, i, 0)
                    : sqlite3_bind_blob(stmt_, i, v.data(), static_cast<int>(v.size()),
                                        SQLITE_TRANSIENT));
  }

  // True when a row is available, false when the statement is done.
  absl::StatusOr<bool> Step() {
    if (bind_rc_ != SQLITE_OK) {
      return SqliteError(db_, bind_rc_, *path_, absl::StrCat("bind for '", sql(), "'"));
    }
    const int rc = sqlite3_step(stmt_);
    if (rc == SQLITE_ROW) return true;
    if (rc == SQLITE_DONE) return false;
    return SqliteError(db_, rc, *path_, absl::StrCat("'", sql(), "'"));
  }
  // Steps a statement that returns no rows (INSERT, UPDATE).
  absl::Status Run() {
    absl::StatusOr<bool> row = Step();
    if (!row.ok()) return row.status();
    return absl::OkStatus();
  }

  sqlite3_stmt* get() const { return stmt_; }
  int64_t Int64(int col) const { return sqlite3_column_int64(stmt_, col); }
  std::string Text(int col) const {
    const unsigned char* text = sqlite3_column_text(stmt_, col);
    return text == nullptr
               ? std::string()
               : std::string(reinterpret_cast<const char*>(text), sqlite3_column_bytes(stmt_, col));
  }
  bool IsNull(int col) const { return sqlite3_column_type(stmt_, col) == SQLITE_NULL; }

 private:
  void Check(int rc) {
    if (rc != SQLITE_OK && bind_rc_ == SQLITE_OK) bind_rc_ = rc;
  }
  const char* sql() const { return sqlite3_sql(stmt_); }

  sqlite3* db_;
  sqlite3_stmt* stmt_;
  const std::string* path_;
  int bind_rc_ = SQLITE_OK;
};

// Rolls the open transaction back when it goes out of scope without a
// successful Commit(). Declare it before any Stmt of the transaction, so the
// statements are reset before the rollback runs.
class TransactionGuard {
 public:
  explicit TransactionGuard(sqlite3* db) : db_(db) {}
  TransactionGuard(const TransactionGuard&) = delete;
  TransactionGuard& operator=(const TransactionGuard&) = delete;
  ~TransactionGuard() {
    // SQLite may already have rolled back by itself (e.g. on SQLITE_FULL).
    if (!committed_ && !sqlite3_get_autocommit(db_)) {
      sqlite3_exec(db_, "ROLLBACK", nullptr, nullptr, nullptr);
    }
  }
  void MarkCommitted() { committed_ = true; }

 private:
  sqlite3* db_;
  bool committed_ = false;
};

class SqliteJobStore final : public JobStore {
 public:
  // Takes ownership of `db` (closed by the destructor, also on failure).
  SqliteJobStore(std::string path, sqlite3* db) : path_(std::move(path)), db_(db) {}
  ~SqliteJobStore() override {
    absl::MutexLock lock(&mu_);
    for (auto& [sql, stmt] : stmts_) sqlite3_finalize(stmt);
    sqlite3_close_v2(db_);
  }

  // Sets the connection up (pragmas), checks that the file is an rpgpe
  // database of this schema version or empty, and creates the schema in an
  // empty one. A foreign file is not modified.
  absl::Status Init() {
    absl::MutexLock lock(&mu_);
    sqlite3_busy_timeout(db_, kBusyTimeoutMs);
    if (absl::Status s = Exec("PRAGMA foreign_keys=ON"); !s.ok()) return s;
    // Identify before switching the journal mode, which writes to the file.
    absl::StatusOr<bool> empty = Identify();
    if (!empty.ok()) return empty.status();
    if (absl::Status s = EnableWal(); !s.ok()) return s;
    if (absl::Status s = Exec("PRAGMA synchronous=FULL"); !s.ok()) return s;

    // Another process may have created the schema since Identify(): decide
    // again under the write lock.
    if (absl::Status s = Exec("BEGIN IMMEDIATE"); !s.ok()) return s;
    TransactionGuard txn(db_);
    empty = Identify();
    if (!empty.ok()) return empty.status();
    if (*empty) {
      if (absl::Status s = Exec(kSchema); !s.ok()) return s;
      if (absl::Status s = Exec(absl::StrCat("PRAGMA application_id=", kApplicationId)); !s.ok()) {
        return s;
      }
      if (absl::Status s = Exec(absl::StrCat("PRAGMA user_version=", kSchemaVersion)); !s.ok()) {
        return s;
      }
    }
    return Commit(txn);
  }

  absl::StatusOr<std::string> CreateJob(const JobSpec& spec, const std::string& name,
                                        int64_t now_unix_ms) override {
    std::string spec_blob;
    if (!JobSpecToProto(spec, name).SerializeToString(&spec_blob)) {
      return absl::InvalidArgumentError("CreateJob: the job spec does not serialize");
    }
    absl::MutexLock lock(&mu_);
    if (absl::Status s = Exec("BEGIN IMMEDIATE"); !s.ok()) return s;
    TransactionGuard txn(db_);
    int64_t seq = 0;
    {
      absl::StatusOr<Stmt> stmt = Prepare("SELECT value FROM meta WHERE key = 'next_job_seq'");
      if (!stmt.ok()) return stmt.status();
      absl::StatusOr<bool> row = stmt->Step();
      if (!row.ok()) return row.status();
      if (!*row) {
        return absl::DataLossError(
            absl::StrCat("job store '", path_, "': meta.next_job_seq is missing"));
      }
      seq = stmt->Int64(0);
    }
    {
      absl::StatusOr<Stmt> stmt = Prepare("UPDATE meta SET value = ? WHERE key = 'next_job_seq'");
      if (!stmt.ok()) return stmt.status();
      stmt->BindInt64(1, seq + 1);
      if (absl::Status s = stmt->Run(); !s.ok()) return s;
    }
    const std::string id = absl::StrCat("j-", seq);
    {
      absl::StatusOr<Stmt> stmt = Prepare(
          "INSERT INTO jobs(id, seq, spec, state, error, iterations_done, checkpoint, result, "
          "created_ms, updated_ms) VALUES(?, ?, ?, ?, '', 0, NULL, NULL, ?, ?)");
      if (!stmt.ok()) return stmt.status();
      stmt->BindText(1, id);
      stmt->BindInt64(2, seq);
      stmt->BindBlob(3, spec_blob);
      stmt->BindInt64(4, static_cast<int64_t>(JobState::kPending));
      stmt->BindInt64(5, now_unix_ms);
      stmt->BindInt64(6, now_unix_ms);
      if (absl::Status s = stmt->Run(); !s.ok()) return s;
    }
    if (absl::Status s = Commit(txn); !s.ok()) return s;
    return id;
  }

  absl::Status BindSpec(const std::string& id, const JobSpec& spec, const std::string& name,
                        int64_t now_unix_ms) override {
    std::string spec_blob;
    if (!JobSpecToProto(spec, name).SerializeToString(&spec_blob)) {
      return absl::InvalidArgumentError(absl::StrCat("job ", id, ": the spec does not serialize"));
    }
    absl::MutexLock lock(&mu_);
    if (absl::Status s = Exec("BEGIN IMMEDIATE"); !s.ok()) return s;
    TransactionGuard txn(db_);
    absl::StatusOr<Header> header = LoadHeader(id);
    if (!header.ok()) return header.status();
    if (IsFinal(header->state) || header->iterations_done != 0) {
      return absl::FailedPreconditionError(
          absl::StrCat("job ", id, " is ", JobStateName(header->state), " with ",
                       header->iterations_done, " iterations; its spec can no longer change"));
    }
    {
      absl::StatusOr<Stmt> stmt = Prepare("UPDATE jobs SET spec = ?, updated_ms = ? WHERE id = ?");
      if (!stmt.ok()) return stmt.status();
      stmt->BindBlob(1, spec_blob);
      stmt->BindInt64(2, now_unix_ms);
      stmt->BindText(3, id);
      if (absl::Status s = stmt->Run(); !s.ok()) return s;
      if (absl::Status s = ExpectOneChange(id); !s.ok()) return s;
    }
    return Commit(txn);
  }

  absl::Status CommitIteration(const std::string& id, const IterationRecord& record,
                               const TrainerState& next, int64_t now_unix_ms) override {
    // The checkpoint continues at the iteration after the committed one; one
    // that does not would make a resumed job repeat or skip iterations.
    if (next.iteration != record.iteration + 1) {
      return absl::InvalidArgumentError(absl::StrCat(
          "job ", id, ": the state after iteration ", record.iteration,
          " must continue at iteration ", record.iteration + 1, ", not ", next.iteration));
    }
    std::string record_blob, state_blob;
    if (!IterationRecordToProto(record).SerializeToString(&record_blob) ||
        !TrainerStateToProto(next).SerializeToString(&state_blob)) {
      return absl::InvalidArgumentError(
          absl::StrCat("job ", id, ": iteration ", record.iteration, " does not serialize"));
    }
    absl::MutexLock lock(&mu_);
    if (absl::Status s = Exec("BEGIN IMMEDIATE"); !s.ok()) return s;
    TransactionGuard txn(db_);
    absl::StatusOr<Header> header = LoadHeader(id);
    if (!header.ok()) return header.status();
    if (IsFinal(header->state)) {
      return absl::FailedPreconditionError(
          absl::StrCat("job ", id, " is ", JobStateName(header->state),
                       "; cannot commit iteration ", record.iteration));
    }
    if (record.iteration != header->iterations_done) {
      return absl::FailedPreconditionError(
          absl::StrCat("job ", id, ": iteration ", record.iteration,
                       " committed out of order, expected ", header->iterations_done));
    }
    {
      absl::StatusOr<Stmt> stmt =
          Prepare("INSERT INTO iterations(job_id, iteration, record, state) VALUES(?, ?, ?, ?)");
      if (!stmt.ok()) return stmt.status();
      stmt->BindText(1, id);
      stmt->BindInt64(2, record.iteration);
      stmt->BindBlob(3, record_blob);
      stmt->BindBlob(4, state_blob);
      if (absl::Status s = stmt->Run(); !s.ok()) return s;
    }
    {
      absl::StatusOr<Stmt> stmt = Prepare(
          "UPDATE jobs SET checkpoint = ?, iterations_done = iterations_done + 1, "
          "updated_ms = ? WHERE id = ? AND iterations_done = ?");
      if (!stmt.ok()) return stmt.status();
      stmt->BindBlob(1, state_blob);
      stmt->BindInt64(2, now_unix_ms);
      stmt->BindText(3, id);
      stmt->BindInt64(4, header->iterations_done);
      if (absl::Status s = stmt->Run(); !s.ok()) return s;
      if (absl::Status s = ExpectOneChange(id); !s.ok()) return s;
    }
    return Commit(txn);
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
    absl::MutexLock lock(&mu_);
    if (absl::Status s = Exec("BEGIN IMMEDIATE"); !s.ok()) return s;
    TransactionGuard txn(db_);
    absl::StatusOr<Header> header = LoadHeader(id);
    if (!header.ok()) return header.status();
    if (IsFinal(header->state)) {
      return absl::FailedPreconditionError(
          absl::StrCat("job ", id, " is already ", JobStateName(header->state),
                       "; cannot change its state to ", JobStateName(state)));
    }
    {
      absl::StatusOr<Stmt> stmt =
          Prepare("UPDATE jobs SET state = ?, error = ?, updated_ms = ? WHERE id = ?");
      if (!stmt.ok()) return stmt.status();
      stmt->BindInt64(1, static_cast<int64_t>(state));
      stmt->BindText(2, error);
      stmt->BindInt64(3, now_unix_ms);
      stmt->BindText(4, id);
      if (absl::Status s = stmt->Run(); !s.ok()) return s;
      if (absl::Status s = ExpectOneChange(id); !s.ok()) return s;
    }
    return Commit(txn);
  }

  absl::Status Finish(const std::string& id, const TrainingResult& result,
                      int64_t now_unix_ms) override {
    std::string result_blob;
    if (!TrainingResultToProto(result).SerializeToString(&result_blob)) {
      return absl::InvalidArgumentError(absl::StrCat("job ", id, ": result does not serialize"));
    }
    absl::MutexLock lock(&mu_);
    if (absl::Status s = Exec("BEGIN IMMEDIATE"); !s.ok()) return s;
    TransactionGuard txn(db_);
    absl::StatusOr<Header> header = LoadHeader(id);
    if (!header.ok()) return header.status();
    if (IsFinal(header->state)) {
      return absl::FailedPreconditionError(absl::StrCat(
          "job ", id, " is already ", JobStateName(header->state), "; cannot finish it"));
    }
    {
      absl::StatusOr<Stmt> stmt =
          Prepare("UPDATE jobs SET state = ?, error = '', result = ?, updated_ms = ? WHERE id = ?");
      if (!stmt.ok()) return stmt.status();
      stmt->BindInt64(1, static_cast<int64_t>(JobState::kSucceeded));
      stmt->BindBlob(2, result_blob);
      stmt->BindInt64(3, now_unix_ms);
      stmt->BindText(4, id);
      if (absl::Status s = stmt->Run(); !s.ok()) return s;
      if (absl::Status s = ExpectOneChange(id); !s.ok()) return s;
    }
    return Commit(txn);
  }

  absl::StatusOr<StoredJob> GetJob(const std::string& id) override {
    absl::MutexLock lock(&mu_);
    absl::StatusOr<Stmt> stmt = Prepare(absl::StrCat(kSelectJobs, " WHERE j.id = ?"));
    if (!stmt.ok()) return stmt.status();
    stmt->BindText(1, id);
    absl::StatusOr<bool> row = stmt->Step();
    if (!row.ok()) return row.status();
    if (!*row) return NotFound(id);
    return ReadJob(*stmt);
  }

  absl::StatusOr<std::vector<StoredJob>> ListJobs() override {
    absl::MutexLock lock(&mu_);
    absl::StatusOr<Stmt> stmt = Prepare(absl::StrCat(kSelectJobs, " ORDER BY j.seq"));
    if (!stmt.ok()) return stmt.status();
    std::vector<StoredJob> jobs;
    while (true) {
      absl::StatusOr<bool> row = stmt->Step();
      if (!row.ok()) return row.status();
      if (!*row) break;
      absl::StatusOr<StoredJob> job = ReadJob(*stmt);
      if (!job.ok()) return job.status();
      jobs.push_back(*std::move(job));
    }
    return jobs;
  }

  absl::StatusOr<std::vector<IterationRecord>> History(const std::string& id) override {
    return ReadHistory(id, 0, std::numeric_limits<int64_t>::max(), /*whole=*/true);
  }

  absl::StatusOr<std::vector<IterationRecord>> HistoryRange(const std::string& id, int64_t from,
                                                            int64_t to) override {
    return ReadHistory(id, from, to, /*whole=*/false);
  }

  absl::StatusOr<std::vector<std::string>> UnfinishedJobIds() override {
    absl::MutexLock lock(&mu_);
    absl::StatusOr<Stmt> stmt = Prepare(absl::StrCat(
        "SELECT id FROM jobs WHERE state NOT IN (", static_cast<int>(JobState::kSucceeded), ", ",
        static_cast<int>(JobState::kFailed), ", ", static_cast<int>(JobState::kCancelled),
        ") ORDER BY seq"));
    if (!stmt.ok()) return stmt.status();
    std::vector<std::string> ids;
    while (true) {
      absl::StatusOr<bool> row = stmt->Step();
      if (!row.ok()) return row.status();
      if (!*row) break;
      ids.push_back(stmt->Text(0));
    }
    return ids;
  }

 private:
  // Iterations [from, to) of job `id` in one read transaction, so the
  // existence check and the rows are one snapshot. Rows must be consecutive
  // from max(from, 0); with `whole`, they must also number iterations_done.
  absl::StatusOr<std::vector<IterationRecord>> ReadHistory(const std::string& id, int64_t from,
                                                           int64_t to, bool whole) {
    absl::MutexLock lock(&mu_);
    if (absl::Status s = Exec("BEGIN"); !s.ok()) return s;
    TransactionGuard txn(db_);
    absl::StatusOr<Header> header = LoadHeader(id);
    if (!header.ok()) return header.status();
    std::vector<IterationRecord> records;
    {
      absl::StatusOr<Stmt> stmt = Prepare(
          "SELECT iteration, record FROM iterations WHERE job_id = ? AND iteration >= ? AND "
          "iteration < ? ORDER BY iteration");
      if (!stmt.ok()) return stmt.status();
      stmt->BindText(1, id);
      stmt->BindInt64(2, from);
      stmt->BindInt64(3, to);
      int64_t expected = std::max<int64_t>(from, 0);
      while (true) {
        absl::StatusOr<bool> row = stmt->Step();
        if (!row.ok()) return row.status();
        if (!*row) break;
        const int64_t iteration = stmt->Int64(0);
        v1::IterationRecord record;
        if (absl::Status s =
                ParseBlob(stmt->get(), 1, id,
                          absl::StrCat("iterations.record (iteration ", iteration, ")"), &record);
            !s.ok()) {
          return s;
        }
        if (iteration != expected || record.iteration() != iteration) {
          return absl::DataLossError(absl::StrCat(
              "job ", id, ": iteration row ", iteration, " (record says ", record.iteration(),
              ") found where iteration ", expected, " was expected"));
        }
        records.push_back(IterationRecordFromProto(record));
        ++expected;
      }
    }
    if (whole && static_cast<int64_t>(records.size()) != header->iterations_done) {
      return absl::DataLossError(absl::StrCat("job ", id, ": ", records.size(),
                                              " iteration rows but iterations_done is ",
                                              header->iterations_done));
    }
    if (absl::Status s = Commit(txn); !s.ok()) return s;
    return records;
  }

  struct Header {
    JobState state = JobState::kPending;
    int64_t iterations_done = 0;
  };

  // Runs `sql` (one or more statements without parameters or results).
  absl::Status Exec(const std::string& sql) ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) {
    const int rc = sqlite3_exec(db_, sql.c_str(), nullptr, nullptr, nullptr);
    if (rc != SQLITE_OK) return SqliteError(db_, rc, path_, absl::StrCat("'", sql, "'"));
    return absl::OkStatus();
  }

  // Commits the transaction `txn` guards; on failure the guard rolls it back.
  absl::Status Commit(TransactionGuard& txn) ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) {
    if (absl::Status s = Exec("COMMIT"); !s.ok()) return s;
    txn.MarkCommitted();
    return absl::OkStatus();
  }

  // The cached prepared statement for `sql`, prepared on first use.
  absl::StatusOr<Stmt> Prepare(const std::string& sql) ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) {
    auto it = stmts_.find(sql);
    if (it == stmts_.end()) {
      sqlite3_stmt* stmt = nullptr;
      const int rc = sqlite3_prepare_v3(db_, sql.c_str(), static_cast<int>(sql.size()),
                                        SQLITE_PREPARE_PERSISTENT, &stmt, nullptr);
      if (rc != SQLITE_OK) {
        sqlite3_finalize(stmt);
        return SqliteError(db_, rc, path_, absl::StrCat("preparing '", sql, "'"));
      }
      it = stmts_.emplace(sql, stmt).first;
    }
    return Stmt(db_, it->second, &path_);
  }

  // Internal unless the last statement changed exactly one row (a job row
  // that LoadHeader found in the same transaction).
  absl::Status ExpectOneChange(const std::string& id) ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) {
    const int changes = sqlite3_changes(db_);
    if (changes == 1) return absl::OkStatus();
    return absl::InternalError(
        absl::StrCat("job ", id, ": update changed ", changes, " rows instead of 1"));
  }

  // The state and progress of job `id`; NotFound when there is none.
  absl::StatusOr<Header> LoadHeader(const std::string& id) ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) {
    absl::StatusOr<Stmt> stmt = Prepare("SELECT state, iterations_done FROM jobs WHERE id = ?");
    if (!stmt.ok()) return stmt.status();
    stmt->BindText(1, id);
    absl::StatusOr<bool> row = stmt->Step();
    if (!row.ok()) return row.status();
    if (!*row) return NotFound(id);
    Header header;
    absl::StatusOr<JobState> state = ReadState(*stmt, 0, id);
    if (!state.ok()) return state.status();
    header.state = *state;
    header.iterations_done = stmt->Int64(1);
    return header;
  }

  static absl::StatusOr<JobState> ReadState(const Stmt& stmt, int col, const std::string& id) {
    const int64_t value = stmt.Int64(col);
    absl::StatusOr<JobState> state =
        value < 0 || value > INT32_MAX
            ? absl::InvalidArgumentError("out of range")
            : JobStateFromProto(static_cast<v1::JobState>(static_cast<int>(value)));
    if (!state.ok()) {
      return absl::DataLossError(
          absl::StrCat("job ", id, ": column jobs.state holds invalid value ", value));
    }
    return *state;
  }

  // A row of kSelectJobs, checked against the invariants in the file comment.
  static absl::StatusOr<StoredJob> ReadJob(const Stmt& stmt) {
    StoredJob job;
    job.id = stmt.Text(0);
    v1::JobSpec spec;
    if (absl::Status s = ParseBlob(stmt.get(), 1, job.id, "jobs.spec", &spec); !s.ok()) return s;
    absl::StatusOr<JobSpec> decoded = DecodeJobSpec(spec);
    if (!decoded.ok()) {
      return absl::DataLossError(
          absl::StrCat("job ", job.id, ": column jobs.spec: ", decoded.status().message()));
    }
    job.spec = *std::move(decoded);
    job.name = spec.name();
    absl::StatusOr<JobState> state = ReadState(stmt, 2, job.id);
    if (!state.ok()) return state.status();
    job.state = *state;
    job.error = stmt.Text(3);
    job.iterations_done = stmt.Int64(4);
    if (job.iterations_done < 0) {
      return absl::DataLossError(
          absl::StrCat("job ", job.id, ": column jobs.iterations_done is ", job.iterations_done));
    }
    if (!stmt.IsNull(5)) {
      v1::TrainerState checkpoint;
      if (absl::Status s = ParseBlob(stmt.get(), 5, job.id, "jobs.checkpoint", &checkpoint);
          !s.ok()) {
        return s;
      }
      absl::StatusOr<TrainerState> state = TrainerStateFromProto(checkpoint);
      if (!state.ok()) {
        return absl::DataLossError(
            absl::StrCat("job ", job.id, ": column jobs.checkpoint: ", state.status().message()));
      }
      job.checkpoint = *std::move(state);
    }
    if (!stmt.IsNull(6)) {
      v1::JobResult result;
      if (absl::Status s = ParseBlob(stmt.get(), 6, job.id, "jobs.result", &result); !s.ok()) {
        return s;
      }
      job.result = TrainingResultFromProto(result);
    }
    job.created_unix_ms = stmt.Int64(7);
    job.updated_unix_ms = stmt.Int64(8);
    if (!stmt.IsNull(9)) {
      v1::IterationRecord record;
      if (absl::Status s = ParseBlob(
              stmt.get(), 9, job.id,
              absl::StrCat("iterations.record (iteration ", job.iterations_done - 1, ")"), &record);
          !s.ok()) {
        return s;
      }
      job.latest = IterationRecordFromProto(record);
    }
    if (job.iterations_done > 0 && (!job.latest.has_value() || !job.checkpoint.has_value() ||
                                    job.latest->iteration != job.iterations_done - 1)) {
      return absl::DataLossError(absl::StrCat("job ", job.id, ": ", job.iterations_done,
                                              " iterations committed but the record or "
                                              "checkpoint of the last one is missing"));
    }
    if (job.state == JobState::kSucceeded && !job.result.has_value()) {
      return absl::DataLossError(absl::StrCat("job ", job.id, ": SUCCEEDED without a result"));
    }
    return job;
  }

  // Ok(true) for an empty database (no schema objects, no rpgpe marks),
  // Ok(false) for an rpgpe database of kSchemaVersion with its tables.
  // DataLoss for a damaged file or another application's database,
  // FailedPrecondition for an rpgpe database of another schema version.
  absl::StatusOr<bool> Identify() ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) {
    absl::StatusOr<int64_t> app_id = QueryInt("PRAGMA application_id");
    if (!app_id.ok()) return NotRpgpe(app_id.status());
    absl::StatusOr<int64_t> version = QueryInt("PRAGMA user_version");
    if (!version.ok()) return NotRpgpe(version.status());
    absl::StatusOr<int64_t> objects = QueryInt("SELECT count(*) FROM sqlite_schema");
    if (!objects.ok()) return NotRpgpe(objects.status());
    if (*app_id == 0 && *version == 0 && *objects == 0) return true;
    if (*app_id != kApplicationId) {
      return NotRpgpe(absl::StrCat("it has application_id ", *app_id, " and ", *objects,
                                   " schema objects but no rpgpe marks"));
    }
    if (*version != kSchemaVersion) {
      return absl::FailedPreconditionError(
          absl::StrCat("job store '", path_, "' has schema version ", *version,
                       "; this build reads version ", kSchemaVersion));
    }
    absl::StatusOr<int64_t> tables = QueryInt(
        "SELECT count(*) FROM sqlite_schema WHERE type = 'table' AND "
        "name IN ('meta', 'jobs', 'iterations')");
    if (!tables.ok()) return tables.status();
    if (*tables != 3) {
      return absl::DataLossError(
          absl::StrCat("job store '", path_, "': rpgpe database with tables missing"));
    }
    return false;
  }

  absl::Status NotRpgpe(absl::string_view why) const {
    return absl::DataLossError(
        absl::StrCat("'", path_, "' is not an rpgpe job store database: ", why));
  }
  // A failed read of the file's header: DataLoss (not an SQLite database,
  // damaged) stays DataLoss with the reason; other errors (locks, I/O) pass.
  absl::Status NotRpgpe(const absl::Status& read_error) const {
    if (read_error.code() != absl::StatusCode::kDataLoss) return read_error;
    return NotRpgpe(
        absl::StripPrefix(read_error.message(), absl::StrCat("job store '", path_, "': ")));
  }

  // The integer in the first column of the first row `sql` returns.
  absl::StatusOr<int64_t> QueryInt(const std::string& sql) ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) {
    absl::StatusOr<Stmt> stmt = Prepare(sql);
    if (!stmt.ok()) return stmt.status();
    absl::StatusOr<bool> row = stmt->Step();
    if (!row.ok()) return row.status();
    if (!*row) return absl::InternalError(absl::StrCat("'", sql, "' returned no row"));
    return stmt->Int64(0);
  }

  // Switches to WAL (persistent in the file). In-memory databases cannot use
  // WAL and keep their "memory" journal.
  absl::Status EnableWal() ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) {
    std::string mode;
    {
      // Not cached: a pragma that changes the file runs once.
      sqlite3_stmt* raw = nullptr;
      int rc = sqlite3_prepare_v2(db_, "PRAGMA journal_mode=WAL", -1, &raw, nullptr);
      if (rc == SQLITE_OK) {
        rc = sqlite3_step(raw);
        if (rc == SQLITE_ROW) {
          const unsigned char* text = sqlite3_column_text(raw, 0);
          mode = text == nullptr ? "" : reinterpret_cast<const char*>(text);
          rc = SQLITE_OK;
        }
      }
      if (rc != SQLITE_OK && rc != SQLITE_DONE) {
        absl::Status s = SqliteError(db_, rc, path_, "PRAGMA journal_mode=WAL");
        sqlite3_finalize(raw);
        return s;
      }
      sqlite3_finalize(raw);
    }
    if (mode == "wal") return absl::OkStatus();
    if (mode == "memory" && sqlite3_db_filename(db_, "main") != nullptr &&
        sqlite3_db_filename(db_, "main")[0] == '\0') {
      return absl::OkStatus();
    }
    return absl::UnavailableError(absl::StrCat(
        "job store '", path_, "': cannot enable WAL journal mode (journal mode is '", mode, "')"));
  }

  const std::string path_;
  absl::Mutex mu_;
  sqlite3* const db_ ABSL_GUARDED_BY(mu_);
  std::unordered_map<std::string, sqlite3_stmt*> stmts_ ABSL_GUARDED_BY(mu_);
};

}  // namespace

absl::StatusOr<std::unique_ptr<JobStore>> OpenSqliteJobStore(const std::string& path) {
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
  auto store = std::make_unique<SqliteJobStore>(path, db);
  if (absl::Status s = store->Init(); !s.ok()) return s;
  return store;
}

}  // namespace rpgpe
