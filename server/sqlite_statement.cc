// The SQLite statement helper of the job store (sqlite_statement.h).
#include "server/sqlite_statement.h"

#include <sqlite3.h>

#include <cstdint>
#include <string>
#include <utility>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/string_view.h"
#include "absl/synchronization/mutex.h"

namespace rpgpe {

absl::StatusCode SqliteStatusCode(int rc) {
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

absl::Status SqliteError(sqlite3* db, int rc, const std::string& path, absl::string_view what) {
  const char* msg = db != nullptr ? sqlite3_errmsg(db) : sqlite3_errstr(rc);
  return absl::Status(SqliteStatusCode(rc), absl::StrCat("job store '", path, "': ", what, ": ",
                                                         msg, " (sqlite error ", rc, ")"));
}

// ---------------------------------------------------------------- SqliteStatement

SqliteStatement::SqliteStatement(SqliteStatement&& other) noexcept
    : db_(other.db_),
      stmt_(std::exchange(other.stmt_, nullptr)),
      path_(other.path_),
      bind_rc_(other.bind_rc_) {}

SqliteStatement::~SqliteStatement() {
  if (stmt_ != nullptr) {
    sqlite3_reset(stmt_);
    sqlite3_clear_bindings(stmt_);
  }
}

void SqliteStatement::Bind(int i, int64_t v) { Check(sqlite3_bind_int64(stmt_, i, v)); }

void SqliteStatement::Bind(int i, const std::string& text) {
  Check(sqlite3_bind_text(stmt_, i, text.data(), static_cast<int>(text.size()), SQLITE_TRANSIENT));
}

void SqliteStatement::Bind(int i, SqliteBlob blob) {
  if (blob.bytes == nullptr) {
    Check(sqlite3_bind_null(stmt_, i));
  } else if (blob.bytes->empty()) {
    Check(sqlite3_bind_zeroblob(stmt_, i, 0));
  } else {
    Check(sqlite3_bind_blob(stmt_, i, blob.bytes->data(), static_cast<int>(blob.bytes->size()),
                            SQLITE_TRANSIENT));
  }
}

absl::StatusOr<bool> SqliteStatement::Step() {
  if (bind_rc_ != SQLITE_OK) {
    return SqliteError(db_, bind_rc_, *path_, absl::StrCat("bind for '", sql(), "'"));
  }
  const int rc = sqlite3_step(stmt_);
  if (rc == SQLITE_ROW) return true;
  if (rc == SQLITE_DONE) return false;
  return SqliteError(db_, rc, *path_, absl::StrCat("'", sql(), "'"));
}

absl::Status SqliteStatement::Run() {
  absl::StatusOr<bool> row = Step();
  if (!row.ok()) return row.status();
  return absl::OkStatus();
}

absl::Status SqliteStatement::ForEachRow(absl::FunctionRef<absl::Status()> row) {
  while (true) {
    absl::StatusOr<bool> more = Step();
    if (!more.ok()) return more.status();
    if (!*more) return absl::OkStatus();
    if (absl::Status s = row(); !s.ok()) return s;
  }
}

std::string SqliteStatement::Text(int col) const {
  const unsigned char* text = sqlite3_column_text(stmt_, col);
  return text == nullptr
             ? std::string()
             : std::string(reinterpret_cast<const char*>(text), sqlite3_column_bytes(stmt_, col));
}

std::optional<absl::string_view> SqliteStatement::BlobView(int col) const {
  if (sqlite3_column_type(stmt_, col) != SQLITE_BLOB) return std::nullopt;
  const void* data = sqlite3_column_blob(stmt_, col);
  const int size = sqlite3_column_bytes(stmt_, col);
  return size > 0 ? absl::string_view(static_cast<const char*>(data), size) : absl::string_view();
}

bool SqliteStatement::ParseBlob(int col, google::protobuf::Message* msg) const {
  const void* data = sqlite3_column_blob(stmt_, col);
  const int size = sqlite3_column_bytes(stmt_, col);
  return sqlite3_column_type(stmt_, col) == SQLITE_BLOB &&
         msg->ParseFromArray(size > 0 ? data : "", size);
}

// ---------------------------------------------------------------- SqliteTransaction

SqliteTransaction::~SqliteTransaction() {
  // SQLite may already have rolled back by itself (e.g. on SQLITE_FULL).
  if (!committed_ && !sqlite3_get_autocommit(db_)) {
    sqlite3_exec(db_, "ROLLBACK", nullptr, nullptr, nullptr);
  }
}

// ---------------------------------------------------------------- SqliteConnection

SqliteConnection::~SqliteConnection() {
  absl::MutexLock lock(&mu);
  for (auto& [sql, stmt] : stmts_) sqlite3_finalize(stmt);
  sqlite3_close_v2(db_);
}

absl::Status SqliteConnection::Exec(const std::string& sql) {
  const int rc = sqlite3_exec(db_, sql.c_str(), nullptr, nullptr, nullptr);
  if (rc != SQLITE_OK) return SqliteError(db_, rc, *path_, absl::StrCat("'", sql, "'"));
  return absl::OkStatus();
}

absl::Status SqliteConnection::Commit(SqliteTransaction& txn) {
  if (absl::Status s = Exec("COMMIT"); !s.ok()) return s;
  txn.MarkCommitted();
  return absl::OkStatus();
}

absl::StatusOr<SqliteStatement> SqliteConnection::Prepare(const std::string& sql) {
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
  return SqliteStatement(db_, it->second, path_);
}

absl::Status SqliteConnection::ExpectOneChange(absl::string_view what) {
  const int changes = sqlite3_changes(db_);
  if (changes == 1) return absl::OkStatus();
  return absl::InternalError(
      absl::StrCat(what, ": update changed ", changes, " rows instead of 1"));
}

absl::StatusOr<int64_t> SqliteConnection::QueryInt(const std::string& sql) {
  absl::StatusOr<SqliteStatement> stmt = Prepare(sql);
  if (!stmt.ok()) return stmt.status();
  absl::StatusOr<bool> row = stmt->Step();
  if (!row.ok()) return row.status();
  if (!*row) return absl::InternalError(absl::StrCat("'", sql, "' returned no row"));
  return stmt->Int64(0);
}

}  // namespace rpgpe
