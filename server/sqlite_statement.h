// The SQLite C API as the job store uses it: SQLite errors as absl::Status,
// a connection with its cache of prepared statements, a statement in use
// with typed binds and column reads, and a transaction that rolls back
// unless it was committed. Internal to the SQLite job store
// (sqlite_job_store.cc, sqlite_schema.cc, sqlite_job_rows.cc).
//
//   SqliteConnection& c = ...;
//   absl::MutexLock lock(&c.mu);
//   if (absl::Status s = c.Exec("BEGIN IMMEDIATE"); !s.ok()) return s;
//   SqliteTransaction txn(c.db());
//   if (absl::Status s = c.RunOneChange(absl::StrCat("job ", id),
//                                       "UPDATE jobs SET error = ? WHERE id = ?", error, id);
//       !s.ok()) {
//     return s;  // txn rolls back
//   }
//   return c.Commit(txn);
//
// Thread safety: a SqliteConnection and every statement prepared on it are
// used under the connection's `mu` only.
#ifndef RPGPE_SERVER_SQLITE_STATEMENT_H_
#define RPGPE_SERVER_SQLITE_STATEMENT_H_

#include <sqlite3.h>

#include <cstdint>
#include <optional>
#include <string>
#include <unordered_map>

#include "absl/base/thread_annotations.h"
#include "absl/functional/function_ref.h"
#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"
#include "absl/synchronization/mutex.h"
#include "google/protobuf/message.h"

namespace rpgpe {

// The status code of an SQLite result code: damaged or foreign files are
// DataLoss, conditions that may pass (locks, I/O, full disk, permissions)
// Unavailable, out of memory ResourceExhausted, everything else
// (constraint violations, misuse) Internal.
absl::StatusCode SqliteStatusCode(int rc);

// "job store '<path>': <what>: <sqlite message> (sqlite error <rc>)". `db`
// may be null; then only the generic text of `rc` is used.
absl::Status SqliteError(sqlite3* db, int rc, const std::string& path, absl::string_view what);

// A BLOB parameter: the bytes (always a BLOB, also when empty: an empty
// message is not NULL), or NULL when `bytes` is null.
struct SqliteBlob {
  const std::string* bytes = nullptr;
};
inline SqliteBlob Blob(const std::string& bytes) { return SqliteBlob{&bytes}; }
inline SqliteBlob BlobOrNull(const std::optional<std::string>& bytes) {
  return SqliteBlob{bytes.has_value() ? &*bytes : nullptr};
}

// A cached prepared statement in use: resets it and clears its bindings
// when it goes out of scope, so the next user starts clean. A bind failure
// is remembered and reported by the next Step(), so binds need no checks of
// their own. Parameter indices are 1-based and column indices 0-based, as
// in SQLite.
class SqliteStatement {
 public:
  SqliteStatement(sqlite3* db, sqlite3_stmt* stmt, const std::string* path)
      : db_(db), stmt_(stmt), path_(path) {}
  SqliteStatement(SqliteStatement&& other) noexcept;
  SqliteStatement(const SqliteStatement&) = delete;
  SqliteStatement& operator=(const SqliteStatement&) = delete;
  SqliteStatement& operator=(SqliteStatement&&) = delete;
  ~SqliteStatement();

  void Bind(int i, int64_t v);
  void Bind(int i, const std::string& text);  // TEXT
  void Bind(int i, SqliteBlob blob);          // BLOB or NULL
  // Binds `args` to parameters 1, 2, ... in order.
  template <typename... Args>
  void BindAll(const Args&... args) {
    int i = 0;
    (Bind(++i, args), ...);
  }

  // True when a row is available, false when the statement is done.
  absl::StatusOr<bool> Step();
  // Steps a statement that returns no rows (INSERT, UPDATE, DELETE).
  absl::Status Run();
  // Steps through every row, calling `row` for each; stops at the first
  // error (of SQLite or of `row`) and returns it.
  absl::Status ForEachRow(absl::FunctionRef<absl::Status()> row);

  int64_t Int64(int col) const { return sqlite3_column_int64(stmt_, col); }
  std::string Text(int col) const;
  bool IsNull(int col) const { return sqlite3_column_type(stmt_, col) == SQLITE_NULL; }
  // Parses BLOB column `col` into `msg`; false when the column is not a
  // BLOB or does not parse.
  bool ParseBlob(int col, google::protobuf::Message* msg) const;
  // BLOB column `col`'s bytes, valid until the statement steps again or is
  // reset; nullopt when the column is not a BLOB.
  std::optional<absl::string_view> BlobView(int col) const;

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
// successful SqliteConnection::Commit(). Declare it before any statement of
// the transaction, so the statements are reset before the rollback runs.
class SqliteTransaction {
 public:
  explicit SqliteTransaction(sqlite3* db) : db_(db) {}
  SqliteTransaction(const SqliteTransaction&) = delete;
  SqliteTransaction& operator=(const SqliteTransaction&) = delete;
  ~SqliteTransaction();
  void MarkCommitted() { committed_ = true; }

 private:
  sqlite3* db_;
  bool committed_ = false;
};

// One SQLite connection and its cache of prepared statements. Every use of
// either is under `mu`.
class SqliteConnection {
 public:
  // Takes ownership of `db` (closed by the destructor). `path` names the
  // database in errors and must outlive the connection.
  SqliteConnection(sqlite3* db, const std::string* path) : path_(path), db_(db) {}
  SqliteConnection(const SqliteConnection&) = delete;
  SqliteConnection& operator=(const SqliteConnection&) = delete;
  ~SqliteConnection();

  absl::Mutex mu;

  sqlite3* db() const ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu) { return db_; }
  const std::string& path() const { return *path_; }

  // Runs `sql` (one or more statements without parameters or results).
  absl::Status Exec(const std::string& sql) ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu);
  // Commits the transaction `txn` guards; on failure the guard rolls it back.
  absl::Status Commit(SqliteTransaction& txn) ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu);
  // The cached prepared statement for `sql`, prepared on first use.
  absl::StatusOr<SqliteStatement> Prepare(const std::string& sql) ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu);

  // The statement for `sql` with `args` bound, ready to Step().
  template <typename... Args>
  absl::StatusOr<SqliteStatement> Query(const std::string& sql, const Args&... args)
      ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu) {
    absl::StatusOr<SqliteStatement> stmt = Prepare(sql);
    if (stmt.ok()) stmt->BindAll(args...);
    return stmt;
  }
  // Runs `sql` (no result rows) with `args` bound.
  template <typename... Args>
  absl::Status Run(const std::string& sql, const Args&... args) ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu) {
    absl::StatusOr<SqliteStatement> stmt = Query(sql, args...);
    if (!stmt.ok()) return stmt.status();
    return stmt->Run();
  }
  // Run(), then ExpectOneChange(what): for the update of a row the same
  // transaction found.
  template <typename... Args>
  absl::Status RunOneChange(absl::string_view what, const std::string& sql, const Args&... args)
      ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu) {
    if (absl::Status s = Run(sql, args...); !s.ok()) return s;
    return ExpectOneChange(what);
  }
  // Internal ("<what>: update changed <n> rows instead of 1") unless the
  // last statement changed exactly one row.
  absl::Status ExpectOneChange(absl::string_view what) ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu);

  // The integer in the first column of the first row `sql` returns.
  absl::StatusOr<int64_t> QueryInt(const std::string& sql) ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu);

 private:
  const std::string* const path_;
  sqlite3* const db_ ABSL_GUARDED_BY(mu);
  std::unordered_map<std::string, sqlite3_stmt*> stmts_ ABSL_GUARDED_BY(mu);
};

}  // namespace rpgpe

#endif  // RPGPE_SERVER_SQLITE_STATEMENT_H_
