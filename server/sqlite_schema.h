// The SQLite job store's schema, its invariants and its migrations.
// Internal to the SQLite job store (sqlite_job_store.cc).
//
//   absl::MutexLock lock(&writer.mu);
//   absl::StatusOr<std::string> prefix = SetUpSqliteSchema(writer);
//
// Schema (version 3, marked by PRAGMA application_id and PRAGMA
// user_version):
//   meta(key TEXT PK, value INTEGER)      "next_job_seq": the next job number;
//                                         "id_prefix": the store's random id
//                                         prefix (an integer in [0, 32^5))
//   jobs(id TEXT PK, seq INTEGER UNIQUE, spec BLOB, state INTEGER, error TEXT,
//        iterations_done INTEGER, checkpoint BLOB NULL, result BLOB NULL,
//        created_ms INTEGER, updated_ms INTEGER, first_iteration INTEGER,
//        forked_from TEXT)
//   iterations(job_id TEXT -> jobs.id, iteration INTEGER, record BLOB,
//              vectors BLOB NULL, PRIMARY KEY(job_id, iteration))
// Job ids: "j-<prefix>-<seq>", the prefix five characters of Crockford's
// base 32 (digits and lowercase letters without i, l, o, u), so that stores
// created apart (several coordinators) give different ids. Jobs created
// before version 3 keep their ids "j-<seq>".
// BLOB columns hold serialized rpgpe.v1 messages, the store's private
// encoding of the domain types it is given (proto/convert.h): spec: JobSpec
// (resolved, every field set; its name field holds the job's name),
// checkpoint: TrainerState, result: JobResult, record: IterationRecord
// without its d-sized fields (eta, tau, eta_next, tau_next, direction),
// vectors: an IterationRecord holding only those five (NULL when the
// iteration's vectors were not recorded). state holds the JobState's value
// (sqlite_job_rows.h reads and writes them).
// iterations is a rowid table (not WITHOUT ROWID): its rows can be large,
// and record comes before vectors so that reading record alone does not
// read the vectors' overflow pages.
//
// Version 1 (until 2026-12) had iterations(job_id, iteration, record,
// state) WITHOUT ROWID, the whole record in record and the state after each
// iteration in state; SetUpSqliteSchema migrates such a file in place in one
// transaction (records split, per-iteration states dropped: the checkpoint
// already holds the last one).
//
// Version 2 (until 2026-12-17) had neither the id prefix nor the columns
// first_iteration and forked_from; SetUpSqliteSchema adds them (0 and '')
// and a random prefix.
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
#ifndef RPGPE_SERVER_SQLITE_SCHEMA_H_
#define RPGPE_SERVER_SQLITE_SCHEMA_H_

#include <string>

#include "absl/base/thread_annotations.h"
#include "absl/status/statusor.h"
#include "server/sqlite_statement.h"

namespace rpgpe {

// How long a statement waits for another connection's lock before failing
// with SQLITE_BUSY (reported as Unavailable).
inline constexpr int kSqliteBusyTimeoutMs = 10000;

// Sets up the writer connection of a store: foreign keys on, WAL journal
// (in-memory databases keep their "memory" journal), synchronous=FULL;
// checks that the file is an rpgpe database of the current schema version,
// of version 1 or 2 (migrated in place, in one transaction) or empty
// (the schema is created, with a random id prefix), and returns the
// store's id prefix (five characters). A foreign file is not modified.
// DataLoss for a damaged file or another application's database (naming
// c.path()), FailedPrecondition for an rpgpe database of an unknown schema
// version, Unavailable for locks and I/O.
absl::StatusOr<std::string> SetUpSqliteSchema(SqliteConnection& c)
    ABSL_EXCLUSIVE_LOCKS_REQUIRED(c.mu);

}  // namespace rpgpe

#endif  // RPGPE_SERVER_SQLITE_SCHEMA_H_
