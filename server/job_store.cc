// SqliteJobStore: the JobStore in one SQLite database, through the SQLite C
// API.
//
// Schema (version kSchemaVersion = 3, marked by PRAGMA application_id and
// PRAGMA user_version):
//   meta(key TEXT PK, value INTEGER)      "next_job_seq": the next job number;
//                                         "id_prefix": the store's random id
//                                         prefix (an integer in [0, 32^5))
//   jobs(id TEXT PK, seq INTEGER UNIQUE, spec BLOB, state INTEGER, error TEXT,
//        iterations_done INTEGER, checkpoint BLOB NULL, result BLOB NULL,
//        created_ms INTEGER, updated_ms INTEGER, first_iteration INTEGER,
//        forked_from TEXT)
// Job ids: "j-<prefix>-<seq>", the prefix five characters of
// kPrefixAlphabet (IdPrefixText), so that stores created apart (several
// coordinators) give different ids. Jobs created before version 3 keep
// their ids "j-<seq>".
//   iterations(job_id TEXT -> jobs.id, iteration INTEGER, record BLOB,
//              vectors BLOB NULL, PRIMARY KEY(job_id, iteration))
// BLOB columns hold serialized rpgpe.v1 messages, the store's private
// encoding of the domain types it is given (proto/convert.h): spec: JobSpec
// (resolved, every field set; its name field holds the job's name),
// checkpoint: TrainerState, result: JobResult, record: IterationRecord
// without its d-sized fields (eta, tau, eta_next, tau_next, direction),
// vectors: an IterationRecord holding only those five (NULL when the
// iteration's vectors were not recorded). state holds the JobState's value.
// iterations is a rowid table (not WITHOUT ROWID): its rows can be large,
// and record comes before vectors so that reading record alone does not
// read the vectors' overflow pages.
//
// Version 1 (until 2026-12) had iterations(job_id, iteration, record,
// state) WITHOUT ROWID, the whole record in record and the state after each
// iteration in state; Init() migrates such a file in place in one
// transaction (records split, per-iteration states dropped: the checkpoint
// already holds the last one).
//
// Version 2 (until 2026-12-17) had neither the id prefix nor the columns
// first_iteration and forked_from; Init() adds them (0 and '') and a
// random prefix.
//
// Invariants kept by every write (each write is one transaction):
//   * iterations holds exactly the rows first_iteration..iterations_done-1
//     of a job (first_iteration is 0 except for a fork, which continues its
//     parent's iterations: CreateFork);
//   * checkpoint is NULL iff iterations_done == 0, and otherwise is the
//     state to continue from after iteration iterations_done-1 (its
//     iteration field is iterations_done; for a fork with no iteration of
//     its own yet, the parent's state it starts from); it is replaced in
//     place by every commit, there is one per job;
//   * record never holds a d-sized field; vectors is NULL or holds only them;
//   * result is non-NULL iff state == SUCCEEDED;
//   * meta.next_job_seq is greater than every jobs.seq ever handed out, so an
//     id is never reused (also across restarts, also after DeleteJob).
//
// Concurrency: a writer connection, every use of it (and of its cached
// prepared statements) under its mutex. Writes use BEGIN IMMEDIATE so
// another process that opened the same file waits (busy_timeout) instead of
// failing mid-way. On a file database the reads use a second connection,
// opened SQLITE_OPEN_READONLY, with its own mutex and statement cache: in
// WAL mode a reader sees the last committed snapshot and never waits for
// the writer's open transaction or its fsync. An in-memory database has one
// connection, shared by reads and writes.

#include "server/job_store.h"

#include <sqlite3.h>

#include <algorithm>
#include <cstdint>
#include <functional>
#include <limits>
#include <memory>
#include <optional>
#include <random>
#include <string>
#include <unordered_map>
#include <utility>
#include <vector>

#include "absl/base/thread_annotations.h"
#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/strings/cord.h"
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
constexpr int64_t kSchemaVersion = 3;
// The characters of an id prefix: digits and lowercase letters without i,
// l, o and u (Crockford's base 32), so a prefix reads back unambiguously.
constexpr char kPrefixAlphabet[] = "0123456789abcdefghjkmnpqrstvwxyz";
constexpr int kPrefixLength = 5;  // 32^5 = 2^25 prefixes
// How long a statement waits for another connection's lock before failing
// with SQLITE_BUSY (reported as Unavailable).
constexpr int kBusyTimeoutMs = 10000;

constexpr const char* kIterationsTable = R"sql(
CREATE TABLE iterations(
  job_id TEXT NOT NULL REFERENCES jobs(id) ON DELETE CASCADE,
  iteration INTEGER NOT NULL,
  record BLOB NOT NULL,
  vectors BLOB,
  PRIMARY KEY(job_id, iteration)
);
)sql";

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
  updated_ms INTEGER NOT NULL,
  first_iteration INTEGER NOT NULL DEFAULT 0,
  forked_from TEXT NOT NULL DEFAULT ''
);
INSERT INTO meta(key, value) VALUES('next_job_seq', 1);
)sql";

// Version 2 -> 3: the columns of forks (after MigrateFromVersion1 for a
// version-1 file); the prefix is added by AddIdPrefix.
constexpr const char* kMigrateToVersion3 = R"sql(
ALTER TABLE jobs ADD COLUMN first_iteration INTEGER NOT NULL DEFAULT 0;
ALTER TABLE jobs ADD COLUMN forked_from TEXT NOT NULL DEFAULT '';
)sql";

// The text of prefix number `value` (kPrefixLength characters).
std::string IdPrefixText(int64_t value) {
  std::string out(kPrefixLength, '0');
  for (int i = kPrefixLength - 1; i >= 0; --i) {
    out[i] = kPrefixAlphabet[value & 31];
    value >>= 5;
  }
  return out;
}

// A fresh random prefix number in [0, 32^kPrefixLength).
int64_t RandomIdPrefix() {
  std::random_device device;
  const uint64_t bits = (static_cast<uint64_t>(device()) << 32) ^ device();
  return static_cast<int64_t>(bits & ((uint64_t{1} << (5 * kPrefixLength)) - 1));
}

// Columns of a job row as GetJob and ListJobs read them; 9 and 10 are the
// record and vectors of the job's last committed iteration (NULL before the
// first).
constexpr const char* kSelectJobs =
    "SELECT j.id, j.spec, j.state, j.error, j.iterations_done, j.checkpoint, j.result, "
    "j.created_ms, j.updated_ms, i.record, i.vectors, j.first_iteration, j.forked_from "
    "FROM jobs AS j LEFT JOIN iterations AS i "
    "ON i.job_id = j.id AND i.iteration = j.iterations_done - 1";

// Moves the d-sized fields of `record` (eta, tau, eta_next, tau_next,
// direction) into `vectors`, which holds nothing else. False when `record`
// has none (then `vectors` stays empty).
bool SplitVectors(v1::IterationRecord* record, v1::IterationRecord* vectors) {
  vectors->Clear();
  vectors->mutable_eta()->Swap(record->mutable_eta());
  vectors->mutable_tau()->Swap(record->mutable_tau());
  vectors->mutable_eta_next()->Swap(record->mutable_eta_next());
  vectors->mutable_tau_next()->Swap(record->mutable_tau_next());
  vectors->mutable_direction()->Swap(record->mutable_direction());
  return vectors->eta_size() + vectors->tau_size() + vectors->eta_next_size() +
             vectors->tau_next_size() + vectors->direction_size() >
         0;
}

// The inverse of SplitVectors: moves the five fields of `vectors` into
// `record`.
void MergeVectors(v1::IterationRecord* vectors, v1::IterationRecord* record) {
  record->mutable_eta()->Swap(vectors->mutable_eta());
  record->mutable_tau()->Swap(vectors->mutable_tau());
  record->mutable_eta_next()->Swap(vectors->mutable_eta_next());
  record->mutable_tau_next()->Swap(vectors->mutable_tau_next());
  record->mutable_direction()->Swap(vectors->mutable_direction());
}

// A vectors blob holds only the five d-sized fields.
bool OnlyVectors(v1::IterationRecord vectors) {
  v1::IterationRecord rest;
  SplitVectors(&vectors, &rest);
  return vectors.ByteSizeLong() == 0;
}

// A record blob holds none of them.
bool HasVectors(const v1::IterationRecord& record) {
  return record.eta_size() + record.tau_size() + record.eta_next_size() + record.tau_next_size() +
             record.direction_size() >
         0;
}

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

// One SQLite connection and its cache of prepared statements. Every use of
// either is under `mu`.
class Connection {
 public:
  // Takes ownership of `db` (closed by the destructor). `path` names the
  // database in errors and must outlive the connection.
  Connection(sqlite3* db, const std::string* path) : path_(path), db_(db) {}
  Connection(const Connection&) = delete;
  Connection& operator=(const Connection&) = delete;
  ~Connection() {
    absl::MutexLock lock(&mu);
    for (auto& [sql, stmt] : stmts_) sqlite3_finalize(stmt);
    sqlite3_close_v2(db_);
  }

  absl::Mutex mu;

  sqlite3* db() const ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu) { return db_; }
  const std::string& path() const { return *path_; }

  // Runs `sql` (one or more statements without parameters or results).
  absl::Status Exec(const std::string& sql) ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu) {
    const int rc = sqlite3_exec(db_, sql.c_str(), nullptr, nullptr, nullptr);
    if (rc != SQLITE_OK) return SqliteError(db_, rc, *path_, absl::StrCat("'", sql, "'"));
    return absl::OkStatus();
  }

  // Commits the transaction `txn` guards; on failure the guard rolls it back.
  absl::Status Commit(TransactionGuard& txn) ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu) {
    if (absl::Status s = Exec("COMMIT"); !s.ok()) return s;
    txn.MarkCommitted();
    return absl::OkStatus();
  }

  // The cached prepared statement for `sql`, prepared on first use.
  absl::StatusOr<Stmt> Prepare(const std::string& sql) ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu) {
    auto it = stmts_.find(sql);
    if (it == stmts_.end()) {
      sqlite3_stmt* stmt = nullptr;
      const int rc = sqlite3_prepare_v3(db_, sql.c_str(), static_cast<int>(sql.size()),
                                        SQLITE_PREPARE_PERSISTENT, &stmt, nullptr);
      if (rc != SQLITE_OK) {
        sqlite3_finalize(stmt);
        return SqliteError(db_, rc, *path_, absl::StrCat("preparing '", sql, "'"));
      }
      it = stmts_.emplace(sql, stmt).first;
    }
    return Stmt(db_, it->second, path_);
  }

  // The integer in the first column of the first row `sql` returns.
  absl::StatusOr<int64_t> QueryInt(const std::string& sql) ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu) {
    absl::StatusOr<Stmt> stmt = Prepare(sql);
    if (!stmt.ok()) return stmt.status();
    absl::StatusOr<bool> row = stmt->Step();
    if (!row.ok()) return row.status();
    if (!*row) return absl::InternalError(absl::StrCat("'", sql, "' returned no row"));
    return stmt->Int64(0);
  }

 private:
  const std::string* const path_;
  sqlite3* const db_ ABSL_GUARDED_BY(mu);
  std::unordered_map<std::string, sqlite3_stmt*> stmts_ ABSL_GUARDED_BY(mu);
};

struct Header {
  JobState state = JobState::kPending;
  int64_t iterations_done = 0;
  int64_t first_iteration = 0;
};

absl::StatusOr<JobState> ReadState(const Stmt& stmt, int col, const std::string& id) {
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

// The state and progress of job `id`; NotFound when there is none.
absl::StatusOr<Header> LoadHeader(Connection& c, const std::string& id)
    ABSL_EXCLUSIVE_LOCKS_REQUIRED(c.mu) {
  absl::StatusOr<Stmt> stmt =
      c.Prepare("SELECT state, iterations_done, first_iteration FROM jobs WHERE id = ?");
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
  header.first_iteration = stmt->Int64(2);
  return header;
}

// Internal unless the last statement changed exactly one row (a job row
// that LoadHeader found in the same transaction).
absl::Status ExpectOneChange(Connection& c, const std::string& id)
    ABSL_EXCLUSIVE_LOCKS_REQUIRED(c.mu) {
  const int changes = sqlite3_changes(c.db());
  if (changes == 1) return absl::OkStatus();
  return absl::InternalError(
      absl::StrCat("job ", id, ": update changed ", changes, " rows instead of 1"));
}

// The record in column `record_col` of `stmt`, with the vectors of column
// `vectors_col` (-1: not selected; NULL: not recorded) merged in. DataLoss
// naming the job, the iteration and the column when a blob does not parse
// or holds fields it must not.
absl::StatusOr<v1::IterationRecord> ReadRecord(const Stmt& stmt, int record_col, int vectors_col,
                                               const std::string& id, int64_t iteration) {
  v1::IterationRecord record;
  if (absl::Status s =
          ParseBlob(stmt.get(), record_col, id,
                    absl::StrCat("iterations.record (iteration ", iteration, ")"), &record);
      !s.ok()) {
    return s;
  }
  if (HasVectors(record)) {
    return absl::DataLossError(absl::StrCat("job ", id, ": column iterations.record (iteration ",
                                            iteration, ") holds d-sized vectors"));
  }
  if (vectors_col >= 0 && !stmt.IsNull(vectors_col)) {
    v1::IterationRecord vectors;
    if (absl::Status s =
            ParseBlob(stmt.get(), vectors_col, id,
                      absl::StrCat("iterations.vectors (iteration ", iteration, ")"), &vectors);
        !s.ok()) {
      return s;
    }
    if (!OnlyVectors(vectors)) {
      return absl::DataLossError(absl::StrCat("job ", id, ": column iterations.vectors (iteration ",
                                              iteration, ") holds fields other than vectors"));
    }
    MergeVectors(&vectors, &record);
  }
  return record;
}

// A row of kSelectJobs, checked against the invariants in the file comment.
absl::StatusOr<StoredJob> ReadJob(const Stmt& stmt) {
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
  job.first_iteration = stmt.Int64(11);
  job.forked_from = stmt.Text(12);
  if (job.first_iteration < 0 || job.first_iteration > job.iterations_done) {
    return absl::DataLossError(absl::StrCat("job ", job.id, ": column jobs.first_iteration is ",
                                            job.first_iteration, " with ", job.iterations_done,
                                            " iterations done"));
  }
  if (!stmt.IsNull(9)) {
    absl::StatusOr<v1::IterationRecord> record =
        ReadRecord(stmt, 9, 10, job.id, job.iterations_done - 1);
    if (!record.ok()) return record.status();
    job.latest = IterationRecordFromProto(*record);
  }
  if (job.iterations_done > job.first_iteration &&
      (!job.latest.has_value() || job.latest->iteration != job.iterations_done - 1)) {
    return absl::DataLossError(absl::StrCat("job ", job.id, ": ", job.iterations_done,
                                            " iterations committed but the record of the "
                                            "last one is missing"));
  }
  if (job.iterations_done > 0 && !job.checkpoint.has_value()) {
    return absl::DataLossError(absl::StrCat("job ", job.id, ": ", job.iterations_done,
                                            " iterations done but no checkpoint"));
  }
  if (job.checkpoint.has_value() && job.checkpoint->iteration != job.iterations_done) {
    return absl::DataLossError(absl::StrCat(
        "job ", job.id, ": the checkpoint continues at iteration ", job.checkpoint->iteration,
        " but ", job.iterations_done, " iterations are committed"));
  }
  if (job.state == JobState::kSucceeded && !job.result.has_value()) {
    return absl::DataLossError(absl::StrCat("job ", job.id, ": SUCCEEDED without a result"));
  }
  return job;
}

// A batch serialized for the write transaction.
struct EncodedRecord {
  int64_t iteration = 0;
  std::string record;
  std::optional<std::string> vectors;  // nullopt: not recorded (NULL)
};
struct EncodedBatch {
  const std::string* job_id = nullptr;
  int64_t first = 0;
  std::vector<EncodedRecord> records;
  std::string next;
};

// What Identify() found.
enum class FileKind { kEmpty, kCurrent, kVersion1, kVersion2 };

class SqliteJobStore final : public JobStore {
 public:
  // Takes ownership of `db` (closed by the destructor, also on failure).
  SqliteJobStore(std::string path, sqlite3* db, SqliteJobStoreOptions options)
      : path_(std::move(path)),
        options_(std::move(options)),
        writer_(std::make_unique<Connection>(db, &path_)),
        reader_(writer_.get()) {}
  ~SqliteJobStore() override {
    // The reader first: the writer's close, as the last connection, checkpoints the WAL.
    reader_owned_.reset();
    writer_.reset();
  }

  // Sets the writer up (pragmas), checks that the file is an rpgpe database
  // of this schema version, of version 1 (migrated) or empty, creates the
  // schema in an empty one, and opens the read-only reader of a file
  // database. A foreign file is not modified.
  absl::Status Init() {
    {
      Connection& c = *writer_;
      absl::MutexLock lock(&c.mu);
      sqlite3_busy_timeout(c.db(), kBusyTimeoutMs);
      if (absl::Status s = c.Exec("PRAGMA foreign_keys=ON"); !s.ok()) return s;
      // Identify before switching the journal mode, which writes to the file.
      absl::StatusOr<FileKind> kind = Identify(c);
      if (!kind.ok()) return kind.status();
      if (absl::Status s = EnableWal(c); !s.ok()) return s;
      if (absl::Status s = c.Exec("PRAGMA synchronous=FULL"); !s.ok()) return s;

      // Another process may have created or migrated the schema since
      // Identify(): decide again under the write lock.
      if (absl::Status s = c.Exec("BEGIN IMMEDIATE"); !s.ok()) return s;
      TransactionGuard txn(c.db());
      kind = Identify(c);
      if (!kind.ok()) return kind.status();
      if (*kind == FileKind::kEmpty) {
        if (absl::Status s = c.Exec(absl::StrCat(kSchema, kIterationsTable)); !s.ok()) return s;
        if (absl::Status s = c.Exec(absl::StrCat("PRAGMA application_id=", kApplicationId));
            !s.ok()) {
          return s;
        }
      } else if (*kind == FileKind::kVersion1) {
        if (absl::Status s = MigrateFromVersion1(c); !s.ok()) return s;
      }
      if (*kind == FileKind::kVersion1 || *kind == FileKind::kVersion2) {
        if (absl::Status s = c.Exec(kMigrateToVersion3); !s.ok()) return s;
      }
      if (*kind != FileKind::kCurrent) {
        // A new store, or one from before prefixes: its prefix, once.
        absl::StatusOr<Stmt> stmt =
            c.Prepare("INSERT OR IGNORE INTO meta(key, value) VALUES('id_prefix', ?)");
        if (!stmt.ok()) return stmt.status();
        stmt->BindInt64(1, RandomIdPrefix());
        if (absl::Status s = stmt->Run(); !s.ok()) return s;
      }
      {
        absl::StatusOr<Stmt> stmt = c.Prepare("SELECT value FROM meta WHERE key = 'id_prefix'");
        if (!stmt.ok()) return stmt.status();
        absl::StatusOr<bool> row = stmt->Step();
        if (!row.ok()) return row.status();
        const int64_t value = *row ? stmt->Int64(0) : -1;
        if (value < 0 || value >= (int64_t{1} << (5 * kPrefixLength))) {
          return absl::DataLossError(
              absl::StrCat("job store '", path_, "': meta.id_prefix is missing or out of range"));
        }
        id_prefix_ = IdPrefixText(value);
      }
      if (*kind != FileKind::kCurrent) {
        if (absl::Status s = c.Exec(absl::StrCat("PRAGMA user_version=", kSchemaVersion));
            !s.ok()) {
          return s;
        }
      }
      if (absl::Status s = c.Commit(txn); !s.ok()) return s;
      const char* file = sqlite3_db_filename(c.db(), "main");
      if (file == nullptr || file[0] == '\0') return absl::OkStatus();  // in memory: one connection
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
    reader_owned_ = std::make_unique<Connection>(ro, &path_);
    reader_ = reader_owned_.get();
    absl::MutexLock lock(&reader_->mu);
    sqlite3_busy_timeout(reader_->db(), kBusyTimeoutMs);
    return absl::OkStatus();
  }

  const std::string& id_prefix() const override { return id_prefix_; }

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
    Connection& c = *writer_;
    absl::MutexLock lock(&c.mu);
    if (absl::Status s = c.Exec("BEGIN IMMEDIATE"); !s.ok()) return s;
    TransactionGuard txn(c.db());
    absl::StatusOr<Header> header = LoadHeader(c, id);
    if (!header.ok()) return header.status();
    if (!IsFinal(header->state)) {
      return absl::FailedPreconditionError(
          absl::StrCat("job ", id, " is ", JobStateName(header->state),
                       "; only finished jobs (succeeded, failed, cancelled) can be deleted: "
                       "cancel it first"));
    }
    for (const char* sql :
         {"DELETE FROM iterations WHERE job_id = ?", "DELETE FROM jobs WHERE id = ?"}) {
      absl::StatusOr<Stmt> stmt = c.Prepare(sql);
      if (!stmt.ok()) return stmt.status();
      stmt->BindText(1, id);
      if (absl::Status s = stmt->Run(); !s.ok()) return s;
    }
    if (absl::Status s = ExpectOneChange(c, id); !s.ok()) return s;  // the jobs row
    return c.Commit(txn);
  }

  absl::Status Reopen(const std::string& id, int64_t now_unix_ms) override {
    Connection& c = *writer_;
    absl::MutexLock lock(&c.mu);
    if (absl::Status s = c.Exec("BEGIN IMMEDIATE"); !s.ok()) return s;
    TransactionGuard txn(c.db());
    absl::StatusOr<Header> header = LoadHeader(c, id);
    if (!header.ok()) return header.status();
    if (header->state != JobState::kCancelled) {
      return absl::FailedPreconditionError(absl::StrCat(
          "job ", id, " is ", JobStateName(header->state), "; only cancelled jobs can be resumed"));
    }
    {
      absl::StatusOr<Stmt> stmt =
          c.Prepare("UPDATE jobs SET state = ?, error = '', updated_ms = ? WHERE id = ?");
      if (!stmt.ok()) return stmt.status();
      stmt->BindInt64(1, static_cast<int64_t>(JobState::kPending));
      stmt->BindInt64(2, now_unix_ms);
      stmt->BindText(3, id);
      if (absl::Status s = stmt->Run(); !s.ok()) return s;
      if (absl::Status s = ExpectOneChange(c, id); !s.ok()) return s;
    }
    return c.Commit(txn);
  }

  absl::Status BindSpec(const std::string& id, const JobSpec& spec, const std::string& name,
                        int64_t now_unix_ms) override {
    std::string spec_blob;
    if (!JobSpecToProto(spec, name).SerializeToString(&spec_blob)) {
      return absl::InvalidArgumentError(absl::StrCat("job ", id, ": the spec does not serialize"));
    }
    Connection& c = *writer_;
    absl::MutexLock lock(&c.mu);
    if (absl::Status s = c.Exec("BEGIN IMMEDIATE"); !s.ok()) return s;
    TransactionGuard txn(c.db());
    absl::StatusOr<Header> header = LoadHeader(c, id);
    if (!header.ok()) return header.status();
    if (IsFinal(header->state) || header->iterations_done != 0) {
      return absl::FailedPreconditionError(
          absl::StrCat("job ", id, " is ", JobStateName(header->state), " with ",
                       header->iterations_done, " iterations; its spec can no longer change"));
    }
    {
      absl::StatusOr<Stmt> stmt =
          c.Prepare("UPDATE jobs SET spec = ?, updated_ms = ? WHERE id = ?");
      if (!stmt.ok()) return stmt.status();
      stmt->BindBlob(1, spec_blob);
      stmt->BindInt64(2, now_unix_ms);
      stmt->BindText(3, id);
      if (absl::Status s = stmt->Run(); !s.ok()) return s;
      if (absl::Status s = ExpectOneChange(c, id); !s.ok()) return s;
    }
    return c.Commit(txn);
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
    std::vector<EncodedBatch> encoded(batches.size());
    for (size_t b = 0; b < batches.size(); ++b) {
      const IterationBatch& batch = batches[b];
      const std::string& id = batch.job_id;
      if (batch.records.empty()) {
        return absl::InvalidArgumentError(
            absl::StrCat("job ", id, ": a batch of the group commit has no records"));
      }
      const int64_t last = batch.records.back().iteration;
      // The checkpoint continues at the iteration after the last committed
      // one; one that does not would make a resumed job repeat or skip
      // iterations.
      if (batch.next.iteration != last + 1) {
        return absl::InvalidArgumentError(absl::StrCat("job ", id, ": the state after iteration ",
                                                       last, " must continue at iteration ",
                                                       last + 1, ", not ", batch.next.iteration));
      }
      EncodedBatch& out = encoded[b];
      out.job_id = &id;
      out.records.reserve(batch.records.size());
      for (const IterationRecord& record : batch.records) {
        v1::IterationRecord proto = IterationRecordToProto(record);
        v1::IterationRecord vectors;
        EncodedRecord& e = out.records.emplace_back();
        e.iteration = record.iteration;
        bool serialized = true;
        if (SplitVectors(&proto, &vectors)) {
          serialized = vectors.SerializeToString(&e.vectors.emplace());
        }
        if (!serialized || !proto.SerializeToString(&e.record)) {
          return absl::InvalidArgumentError(
              absl::StrCat("job ", id, ": iteration ", record.iteration, " does not serialize"));
        }
      }
      if (!TrainerStateToProto(batch.next).SerializeToString(&out.next)) {
        return absl::InvalidArgumentError(
            absl::StrCat("job ", id, ": the state after iteration ", last, " does not serialize"));
      }
    }

    Connection& c = *writer_;
    absl::MutexLock lock(&c.mu);
    if (absl::Status s = c.Exec("BEGIN IMMEDIATE"); !s.ok()) return s;
    TransactionGuard txn(c.db());
    for (const EncodedBatch& batch : encoded) {
      const std::string& id = *batch.job_id;
      absl::StatusOr<Header> header = LoadHeader(c, id);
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
        absl::StatusOr<Stmt> stmt = c.Prepare(
            "INSERT INTO iterations(job_id, iteration, record, vectors) VALUES(?, ?, ?, ?)");
        if (!stmt.ok()) return stmt.status();
        stmt->BindText(1, id);
        stmt->BindInt64(2, record.iteration);
        stmt->BindBlob(3, record.record);
        if (record.vectors.has_value()) stmt->BindBlob(4, *record.vectors);  // else NULL
        if (absl::Status s = stmt->Run(); !s.ok()) return s;
        ++expected;
      }
      absl::StatusOr<Stmt> stmt = c.Prepare(
          "UPDATE jobs SET checkpoint = ?, iterations_done = ?, updated_ms = ? "
          "WHERE id = ? AND iterations_done = ?");
      if (!stmt.ok()) return stmt.status();
      stmt->BindBlob(1, batch.next);
      stmt->BindInt64(2, expected);
      stmt->BindInt64(3, now_unix_ms);
      stmt->BindText(4, id);
      stmt->BindInt64(5, header->iterations_done);
      if (absl::Status s = stmt->Run(); !s.ok()) return s;
      if (absl::Status s = ExpectOneChange(c, id); !s.ok()) return s;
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
    Connection& c = *writer_;
    absl::MutexLock lock(&c.mu);
    if (absl::Status s = c.Exec("BEGIN IMMEDIATE"); !s.ok()) return s;
    TransactionGuard txn(c.db());
    absl::StatusOr<Header> header = LoadHeader(c, id);
    if (!header.ok()) return header.status();
    if (IsFinal(header->state)) {
      return absl::FailedPreconditionError(
          absl::StrCat("job ", id, " is already ", JobStateName(header->state),
                       "; cannot change its state to ", JobStateName(state)));
    }
    {
      absl::StatusOr<Stmt> stmt =
          c.Prepare("UPDATE jobs SET state = ?, error = ?, updated_ms = ? WHERE id = ?");
      if (!stmt.ok()) return stmt.status();
      stmt->BindInt64(1, static_cast<int64_t>(state));
      stmt->BindText(2, error);
      stmt->BindInt64(3, now_unix_ms);
      stmt->BindText(4, id);
      if (absl::Status s = stmt->Run(); !s.ok()) return s;
      if (absl::Status s = ExpectOneChange(c, id); !s.ok()) return s;
    }
    return c.Commit(txn);
  }

  absl::Status Finish(const std::string& id, const TrainingResult& result,
                      int64_t now_unix_ms) override {
    std::string result_blob;
    if (!TrainingResultToProto(result).SerializeToString(&result_blob)) {
      return absl::InvalidArgumentError(absl::StrCat("job ", id, ": result does not serialize"));
    }
    Connection& c = *writer_;
    absl::MutexLock lock(&c.mu);
    if (absl::Status s = c.Exec("BEGIN IMMEDIATE"); !s.ok()) return s;
    TransactionGuard txn(c.db());
    absl::StatusOr<Header> header = LoadHeader(c, id);
    if (!header.ok()) return header.status();
    if (IsFinal(header->state)) {
      return absl::FailedPreconditionError(absl::StrCat(
          "job ", id, " is already ", JobStateName(header->state), "; cannot finish it"));
    }
    {
      absl::StatusOr<Stmt> stmt = c.Prepare(
          "UPDATE jobs SET state = ?, error = '', result = ?, updated_ms = ? WHERE id = ?");
      if (!stmt.ok()) return stmt.status();
      stmt->BindInt64(1, static_cast<int64_t>(JobState::kSucceeded));
      stmt->BindBlob(2, result_blob);
      stmt->BindInt64(3, now_unix_ms);
      stmt->BindText(4, id);
      if (absl::Status s = stmt->Run(); !s.ok()) return s;
      if (absl::Status s = ExpectOneChange(c, id); !s.ok()) return s;
    }
    return c.Commit(txn);
  }

  absl::StatusOr<StoredJob> GetJob(const std::string& id) override {
    Connection& c = *reader_;
    absl::MutexLock lock(&c.mu);
    absl::StatusOr<Stmt> stmt = c.Prepare(absl::StrCat(kSelectJobs, " WHERE j.id = ?"));
    if (!stmt.ok()) return stmt.status();
    stmt->BindText(1, id);
    absl::StatusOr<bool> row = stmt->Step();
    if (!row.ok()) return row.status();
    if (!*row) return NotFound(id);
    return ReadJob(*stmt);
  }

  absl::StatusOr<std::vector<StoredJob>> ListJobs() override {
    Connection& c = *reader_;
    absl::MutexLock lock(&c.mu);
    absl::StatusOr<Stmt> stmt = c.Prepare(absl::StrCat(kSelectJobs, " ORDER BY j.seq"));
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
    return ReadHistory(id, 0, std::numeric_limits<int64_t>::max(), RecordFields::kAll,
                       /*whole=*/true);
  }

  absl::StatusOr<std::vector<IterationRecord>> HistoryRange(const std::string& id, int64_t from,
                                                            int64_t to,
                                                            RecordFields fields) override {
    return ReadHistory(id, from, to, fields, /*whole=*/false);
  }

  absl::StatusOr<int64_t> FirstIteration(const std::string& id) override {
    Connection& c = *reader_;
    absl::MutexLock lock(&c.mu);
    absl::StatusOr<Header> header = LoadHeader(c, id);
    if (!header.ok()) return header.status();
    return header->first_iteration;
  }

  absl::StatusOr<std::vector<std::string>> UnfinishedJobIds() override {
    Connection& c = *reader_;
    absl::MutexLock lock(&c.mu);
    absl::StatusOr<Stmt> stmt = c.Prepare(absl::StrCat(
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
    Connection& c = *writer_;
    absl::MutexLock lock(&c.mu);
    if (absl::Status s = c.Exec("BEGIN IMMEDIATE"); !s.ok()) return s;
    TransactionGuard txn(c.db());
    int64_t seq = 0;
    {
      absl::StatusOr<Stmt> stmt = c.Prepare("SELECT value FROM meta WHERE key = 'next_job_seq'");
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
      absl::StatusOr<Stmt> stmt = c.Prepare("UPDATE meta SET value = ? WHERE key = 'next_job_seq'");
      if (!stmt.ok()) return stmt.status();
      stmt->BindInt64(1, seq + 1);
      if (absl::Status s = stmt->Run(); !s.ok()) return s;
    }
    const std::string id = absl::StrCat("j-", id_prefix_, "-", seq);
    const int64_t first = start != nullptr ? start->iteration : 0;
    {
      absl::StatusOr<Stmt> stmt = c.Prepare(
          "INSERT INTO jobs(id, seq, spec, state, error, iterations_done, checkpoint, result, "
          "created_ms, updated_ms, first_iteration, forked_from) "
          "VALUES(?, ?, ?, ?, '', ?, ?, NULL, ?, ?, ?, ?)");
      if (!stmt.ok()) return stmt.status();
      stmt->BindText(1, id);
      stmt->BindInt64(2, seq);
      stmt->BindBlob(3, spec_blob);
      stmt->BindInt64(4, static_cast<int64_t>(JobState::kPending));
      stmt->BindInt64(5, first);
      if (start != nullptr) stmt->BindBlob(6, start_blob);  // else NULL
      stmt->BindInt64(7, now_unix_ms);
      stmt->BindInt64(8, now_unix_ms);
      stmt->BindInt64(9, first);
      stmt->BindText(10, parent_id);
      if (absl::Status s = stmt->Run(); !s.ok()) return s;
    }
    if (absl::Status s = c.Commit(txn); !s.ok()) return s;
    return id;
  }

  // Iterations [from, to) of job `id` in one read transaction, so the
  // existence check and the rows are one snapshot. Rows must be consecutive
  // from max(from, 0); with `whole`, they must also number iterations_done.
  // kScalars selects the record column only.
  absl::StatusOr<std::vector<IterationRecord>> ReadHistory(const std::string& id, int64_t from,
                                                           int64_t to, RecordFields fields,
                                                           bool whole) {
    Connection& c = *reader_;
    absl::MutexLock lock(&c.mu);
    if (absl::Status s = c.Exec("BEGIN"); !s.ok()) return s;
    TransactionGuard txn(c.db());
    absl::StatusOr<Header> header = LoadHeader(c, id);
    if (!header.ok()) return header.status();
    std::vector<IterationRecord> records;
    {
      const bool vectors = fields == RecordFields::kAll;
      absl::StatusOr<Stmt> stmt = c.Prepare(
          absl::StrCat("SELECT iteration, record", vectors ? ", vectors" : "",
                       " FROM iterations WHERE job_id = ? AND iteration >= ? AND iteration < ? "
                       "ORDER BY iteration"));
      if (!stmt.ok()) return stmt.status();
      stmt->BindText(1, id);
      stmt->BindInt64(2, from);
      stmt->BindInt64(3, to);
      int64_t expected = std::max<int64_t>(from, header->first_iteration);
      while (true) {
        absl::StatusOr<bool> row = stmt->Step();
        if (!row.ok()) return row.status();
        if (!*row) break;
        const int64_t iteration = stmt->Int64(0);
        absl::StatusOr<v1::IterationRecord> record =
            ReadRecord(*stmt, 1, vectors ? 2 : -1, id, iteration);
        if (!record.ok()) return record.status();
        if (iteration != expected || record->iteration() != iteration) {
          return absl::DataLossError(absl::StrCat(
              "job ", id, ": iteration row ", iteration, " (record says ", record->iteration(),
              ") found where iteration ", expected, " was expected"));
        }
        records.push_back(IterationRecordFromProto(*record));
        ++expected;
      }
    }
    if (whole &&
        static_cast<int64_t>(records.size()) != header->iterations_done - header->first_iteration) {
      return absl::DataLossError(
          absl::StrCat("job ", id, ": ", records.size(), " iteration rows but iterations_done is ",
                       header->iterations_done, " and first_iteration ", header->first_iteration));
    }
    if (absl::Status s = c.Commit(txn); !s.ok()) return s;
    return records;
  }

  // Rewrites a version-1 iterations table as version 2, inside the caller's
  // write transaction: every record split into record and vectors, the
  // per-iteration states dropped (jobs.checkpoint already holds the last
  // one). DataLoss naming the job and iteration for a record that does not
  // parse; the transaction then rolls back and the file stays version 1.
  absl::Status MigrateFromVersion1(Connection& c) ABSL_EXCLUSIVE_LOCKS_REQUIRED(c.mu) {
    std::string create = kIterationsTable;
    create.replace(create.find("iterations("), 11, "iterations_v2(");
    if (absl::Status s = c.Exec(create); !s.ok()) return s;
    {
      absl::StatusOr<Stmt> select =
          c.Prepare("SELECT job_id, iteration, record FROM iterations ORDER BY job_id, iteration");
      if (!select.ok()) return select.status();
      while (true) {
        absl::StatusOr<bool> row = select->Step();
        if (!row.ok()) return row.status();
        if (!*row) break;
        const std::string job_id = select->Text(0);
        const int64_t iteration = select->Int64(1);
        v1::IterationRecord record, vectors;
        if (absl::Status s = ParseBlob(
                select->get(), 2, job_id,
                absl::StrCat("iterations.record (iteration ", iteration, ", schema version 1)"),
                &record);
            !s.ok()) {
          return s;
        }
        std::string record_blob, vectors_blob;
        const bool has_vectors = SplitVectors(&record, &vectors);
        if (!record.SerializeToString(&record_blob) ||
            (has_vectors && !vectors.SerializeToString(&vectors_blob))) {
          return absl::InternalError(
              absl::StrCat("job ", job_id, ": iteration ", iteration, " does not serialize"));
        }
        absl::StatusOr<Stmt> insert = c.Prepare(
            "INSERT INTO iterations_v2(job_id, iteration, record, vectors) VALUES(?, ?, ?, ?)");
        if (!insert.ok()) return insert.status();
        insert->BindText(1, job_id);
        insert->BindInt64(2, iteration);
        insert->BindBlob(3, record_blob);
        if (has_vectors) insert->BindBlob(4, vectors_blob);
        if (absl::Status s = insert->Run(); !s.ok()) return s;
      }
    }
    // The statements on the old table are reset (above); it can go.
    return c.Exec("DROP TABLE iterations; ALTER TABLE iterations_v2 RENAME TO iterations");
  }

  // kEmpty for an empty database (no schema objects, no rpgpe marks),
  // kCurrent for an rpgpe database of kSchemaVersion with its tables,
  // kVersion1 for one of version 1 (to migrate). DataLoss for a damaged file
  // or another application's database, FailedPrecondition for an rpgpe
  // database of another schema version.
  absl::StatusOr<FileKind> Identify(Connection& c) ABSL_EXCLUSIVE_LOCKS_REQUIRED(c.mu) {
    absl::StatusOr<int64_t> app_id = c.QueryInt("PRAGMA application_id");
    if (!app_id.ok()) return NotRpgpe(app_id.status());
    absl::StatusOr<int64_t> version = c.QueryInt("PRAGMA user_version");
    if (!version.ok()) return NotRpgpe(version.status());
    absl::StatusOr<int64_t> objects = c.QueryInt("SELECT count(*) FROM sqlite_schema");
    if (!objects.ok()) return NotRpgpe(objects.status());
    if (*app_id == 0 && *version == 0 && *objects == 0) return FileKind::kEmpty;
    if (*app_id != kApplicationId) {
      return NotRpgpe(absl::StrCat("it has application_id ", *app_id, " and ", *objects,
                                   " schema objects but no rpgpe marks"));
    }
    if (*version != kSchemaVersion && *version != 1 && *version != 2) {
      return absl::FailedPreconditionError(absl::StrCat(
          "job store '", path_, "' has schema version ", *version,
          "; this build reads versions 1 and 2 (migrated on open) and ", kSchemaVersion));
    }
    absl::StatusOr<int64_t> tables = c.QueryInt(
        "SELECT count(*) FROM sqlite_schema WHERE type = 'table' AND "
        "name IN ('meta', 'jobs', 'iterations')");
    if (!tables.ok()) return tables.status();
    if (*tables != 3) {
      return absl::DataLossError(
          absl::StrCat("job store '", path_, "': rpgpe database with tables missing"));
    }
    if (*version == 1) return FileKind::kVersion1;
    return *version == 2 ? FileKind::kVersion2 : FileKind::kCurrent;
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

  // Switches to WAL (persistent in the file). In-memory databases cannot use
  // WAL and keep their "memory" journal.
  absl::Status EnableWal(Connection& c) ABSL_EXCLUSIVE_LOCKS_REQUIRED(c.mu) {
    sqlite3* db = c.db();
    std::string mode;
    {
      // Not cached: a pragma that changes the file runs once.
      sqlite3_stmt* raw = nullptr;
      int rc = sqlite3_prepare_v2(db, "PRAGMA journal_mode=WAL", -1, &raw, nullptr);
      if (rc == SQLITE_OK) {
        rc = sqlite3_step(raw);
        if (rc == SQLITE_ROW) {
          const unsigned char* text = sqlite3_column_text(raw, 0);
          mode = text == nullptr ? "" : reinterpret_cast<const char*>(text);
          rc = SQLITE_OK;
        }
      }
      if (rc != SQLITE_OK && rc != SQLITE_DONE) {
        absl::Status s = SqliteError(db, rc, path_, "PRAGMA journal_mode=WAL");
        sqlite3_finalize(raw);
        return s;
      }
      sqlite3_finalize(raw);
    }
    if (mode == "wal") return absl::OkStatus();
    if (mode == "memory" && sqlite3_db_filename(db, "main") != nullptr &&
        sqlite3_db_filename(db, "main")[0] == '\0') {
      return absl::OkStatus();
    }
    return absl::UnavailableError(absl::StrCat(
        "job store '", path_, "': cannot enable WAL journal mode (journal mode is '", mode, "')"));
  }

  const std::string path_;
  const SqliteJobStoreOptions options_;
  std::string id_prefix_;  // set by Init, then constant
  std::unique_ptr<Connection> writer_;
  std::unique_ptr<Connection> reader_owned_;  // null for an in-memory database
  Connection* reader_;                        // reader_owned_, or writer_ in memory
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

namespace {
constexpr char kFencedPayload[] = "type.rpgpe.dev/store-fenced";
}  // namespace

absl::Status StoreFencedError(std::string_view message) {
  absl::Status status = absl::FailedPreconditionError(
      absl::StrCat("fenced: ", absl::string_view(message.data(), message.size())));
  status.SetPayload(kFencedPayload, absl::Cord("1"));
  return status;
}

bool IsStoreFenced(const absl::Status& status) {
  return absl::IsFailedPrecondition(status) && status.GetPayload(kFencedPayload).has_value();
}

}  // namespace rpgpe
