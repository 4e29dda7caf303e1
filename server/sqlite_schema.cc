// The SQLite job store's schema and migrations (sqlite_schema.h).
#include "server/sqlite_schema.h"

#include <sqlite3.h>

#include <cstdint>
#include <random>
#include <string>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/string_view.h"
#include "absl/strings/strip.h"
#include "rpgpe/v1/rpgpe.pb.h"
#include "server/sqlite_job_rows.h"
#include "server/sqlite_statement.h"

namespace rpgpe {
namespace {

// "RPGE": marks a database created by this store.
constexpr int32_t kApplicationId = 0x52504745;
constexpr int64_t kSchemaVersion = 3;
// The characters of an id prefix: digits and lowercase letters without i,
// l, o and u (Crockford's base 32), so a prefix reads back unambiguously.
constexpr char kPrefixAlphabet[] = "0123456789abcdefghjkmnpqrstvwxyz";
constexpr int kPrefixLength = 5;  // 32^5 = 2^25 prefixes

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
// version-1 file); the prefix is added by CreateOrMigrate.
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

// What Identify() found.
enum class FileKind { kEmpty, kCurrent, kVersion1, kVersion2 };

absl::Status NotRpgpe(const std::string& path, absl::string_view why) {
  return absl::DataLossError(
      absl::StrCat("'", path, "' is not an rpgpe job store database: ", why));
}
// A failed read of the file's header: DataLoss (not an SQLite database,
// damaged) stays DataLoss with the reason; other errors (locks, I/O) pass.
absl::Status NotRpgpe(const std::string& path, const absl::Status& read_error) {
  if (read_error.code() != absl::StatusCode::kDataLoss) return read_error;
  return NotRpgpe(
      path, absl::StripPrefix(read_error.message(), absl::StrCat("job store '", path, "': ")));
}

// kEmpty for an empty database (no schema objects, no rpgpe marks),
// kCurrent for an rpgpe database of kSchemaVersion with its tables,
// kVersion1 / kVersion2 for one of an older version (to migrate). DataLoss
// for a damaged file or another application's database, FailedPrecondition
// for an rpgpe database of another schema version.
absl::StatusOr<FileKind> Identify(SqliteConnection& c) ABSL_EXCLUSIVE_LOCKS_REQUIRED(c.mu) {
  const std::string& path = c.path();
  absl::StatusOr<int64_t> app_id = c.QueryInt("PRAGMA application_id");
  if (!app_id.ok()) return NotRpgpe(path, app_id.status());
  absl::StatusOr<int64_t> version = c.QueryInt("PRAGMA user_version");
  if (!version.ok()) return NotRpgpe(path, version.status());
  absl::StatusOr<int64_t> objects = c.QueryInt("SELECT count(*) FROM sqlite_schema");
  if (!objects.ok()) return NotRpgpe(path, objects.status());
  if (*app_id == 0 && *version == 0 && *objects == 0) return FileKind::kEmpty;
  if (*app_id != kApplicationId) {
    return NotRpgpe(path, absl::StrCat("it has application_id ", *app_id, " and ", *objects,
                                       " schema objects but no rpgpe marks"));
  }
  if (*version != kSchemaVersion && *version != 1 && *version != 2) {
    return absl::FailedPreconditionError(absl::StrCat(
        "job store '", path, "' has schema version ", *version,
        "; this build reads versions 1 and 2 (migrated on open) and ", kSchemaVersion));
  }
  absl::StatusOr<int64_t> tables = c.QueryInt(
      "SELECT count(*) FROM sqlite_schema WHERE type = 'table' AND "
      "name IN ('meta', 'jobs', 'iterations')");
  if (!tables.ok()) return tables.status();
  if (*tables != 3) {
    return absl::DataLossError(
        absl::StrCat("job store '", path, "': rpgpe database with tables missing"));
  }
  if (*version == 1) return FileKind::kVersion1;
  return *version == 2 ? FileKind::kVersion2 : FileKind::kCurrent;
}

// Switches to WAL (persistent in the file). In-memory databases cannot use
// WAL and keep their "memory" journal.
absl::Status EnableWal(SqliteConnection& c) ABSL_EXCLUSIVE_LOCKS_REQUIRED(c.mu) {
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
      absl::Status s = SqliteError(db, rc, c.path(), "PRAGMA journal_mode=WAL");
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
      "job store '", c.path(), "': cannot enable WAL journal mode (journal mode is '", mode, "')"));
}

// Rewrites a version-1 iterations table as version 2, inside the caller's
// write transaction: every record split into record and vectors, the
// per-iteration states dropped (jobs.checkpoint already holds the last
// one). DataLoss naming the job and iteration for a record that does not
// parse; the transaction then rolls back and the file stays version 1.
absl::Status MigrateFromVersion1(SqliteConnection& c) ABSL_EXCLUSIVE_LOCKS_REQUIRED(c.mu) {
  std::string create = kIterationsTable;
  create.replace(create.find("iterations("), 11, "iterations_v2(");
  if (absl::Status s = c.Exec(create); !s.ok()) return s;
  {
    absl::StatusOr<SqliteStatement> select =
        c.Prepare("SELECT job_id, iteration, record FROM iterations ORDER BY job_id, iteration");
    if (!select.ok()) return select.status();
    absl::Status copied = select->ForEachRow([&]() ABSL_EXCLUSIVE_LOCKS_REQUIRED(c.mu) {
      const std::string job_id = select->Text(0);
      const int64_t iteration = select->Int64(1);
      v1::IterationRecord record, vectors;
      if (absl::Status s = ParseColumn(
              *select, 2, job_id,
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
      return c.Run(
          "INSERT INTO iterations_v2(job_id, iteration, record, vectors) VALUES(?, ?, ?, ?)",
          job_id, iteration, Blob(record_blob), has_vectors ? Blob(vectors_blob) : SqliteBlob{});
    });
    if (!copied.ok()) return copied;
  }
  // The statements on the old table are reset (above); it can go.
  return c.Exec("DROP TABLE iterations; ALTER TABLE iterations_v2 RENAME TO iterations");
}

// Inside the write transaction: creates the schema of an empty file or
// migrates an old one to kSchemaVersion, and returns the store's prefix
// (drawn now for a new store or one from before prefixes).
absl::StatusOr<std::string> CreateOrMigrate(SqliteConnection& c, FileKind kind)
    ABSL_EXCLUSIVE_LOCKS_REQUIRED(c.mu) {
  if (kind == FileKind::kEmpty) {
    if (absl::Status s = c.Exec(absl::StrCat(kSchema, kIterationsTable)); !s.ok()) return s;
    if (absl::Status s = c.Exec(absl::StrCat("PRAGMA application_id=", kApplicationId)); !s.ok()) {
      return s;
    }
  } else if (kind == FileKind::kVersion1) {
    if (absl::Status s = MigrateFromVersion1(c); !s.ok()) return s;
  }
  if (kind == FileKind::kVersion1 || kind == FileKind::kVersion2) {
    if (absl::Status s = c.Exec(kMigrateToVersion3); !s.ok()) return s;
  }
  if (kind != FileKind::kCurrent) {
    // A new store, or one from before prefixes: its prefix, once.
    if (absl::Status s = c.Run("INSERT OR IGNORE INTO meta(key, value) VALUES('id_prefix', ?)",
                               RandomIdPrefix());
        !s.ok()) {
      return s;
    }
  }
  std::string prefix;
  {
    absl::StatusOr<SqliteStatement> stmt =
        c.Prepare("SELECT value FROM meta WHERE key = 'id_prefix'");
    if (!stmt.ok()) return stmt.status();
    absl::StatusOr<bool> row = stmt->Step();
    if (!row.ok()) return row.status();
    const int64_t value = *row ? stmt->Int64(0) : -1;
    if (value < 0 || value >= (int64_t{1} << (5 * kPrefixLength))) {
      return absl::DataLossError(
          absl::StrCat("job store '", c.path(), "': meta.id_prefix is missing or out of range"));
    }
    prefix = IdPrefixText(value);
  }
  if (kind != FileKind::kCurrent) {
    if (absl::Status s = c.Exec(absl::StrCat("PRAGMA user_version=", kSchemaVersion)); !s.ok()) {
      return s;
    }
  }
  return prefix;
}

}  // namespace

absl::StatusOr<std::string> SetUpSqliteSchema(SqliteConnection& c) {
  if (absl::Status s = c.Exec("PRAGMA foreign_keys=ON"); !s.ok()) return s;
  // Identify before switching the journal mode, which writes to the file.
  absl::StatusOr<FileKind> kind = Identify(c);
  if (!kind.ok()) return kind.status();
  if (absl::Status s = EnableWal(c); !s.ok()) return s;
  if (absl::Status s = c.Exec("PRAGMA synchronous=FULL"); !s.ok()) return s;

  // Another process may have created or migrated the schema since
  // Identify(): decide again under the write lock.
  if (absl::Status s = c.Exec("BEGIN IMMEDIATE"); !s.ok()) return s;
  SqliteTransaction txn(c.db());
  kind = Identify(c);
  if (!kind.ok()) return kind.status();
  absl::StatusOr<std::string> prefix = CreateOrMigrate(c, *kind);
  if (!prefix.ok()) return prefix.status();
  if (absl::Status s = c.Commit(txn); !s.ok()) return s;
  return prefix;
}

}  // namespace rpgpe
