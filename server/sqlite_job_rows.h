// How the SQLite job store's rows hold the domain values (the schema:
// sqlite_schema.h): decoding a jobs row (checked against the invariants),
// an iteration's record and vectors, a job's state and progress; encoding a
// group commit's batches. Internal to the SQLite job store.
//
//   absl::StatusOr<SqliteStatement> stmt =
//       c.Query(absl::StrCat(kSelectJobs, " WHERE j.id = ?"), id);
//   ... stmt->Step() ...
//   absl::StatusOr<StoredJob> job = ReadJob(*stmt);
//
// Every decoding error is DataLoss naming the job and the column.
#ifndef RPGPE_SERVER_SQLITE_JOB_ROWS_H_
#define RPGPE_SERVER_SQLITE_JOB_ROWS_H_

#include <cstdint>
#include <optional>
#include <string>
#include <vector>

#include "absl/base/thread_annotations.h"
#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"
#include "rpgpe/v1/rpgpe.pb.h"
#include "server/job_store.h"
#include "server/sqlite_statement.h"
#include "service/job.h"

namespace rpgpe {

// NotFound: "job '<id>' not found".
absl::Status JobNotFoundError(const std::string& id);

// Moves the d-sized fields of `record` (eta, tau, eta_next, tau_next,
// direction) into `vectors`, which holds nothing else. False when `record`
// has none (then `vectors` stays empty).
bool SplitVectors(v1::IterationRecord* record, v1::IterationRecord* vectors);

// Parses BLOB column `col` of `stmt` into `msg`; DataLoss naming the job
// and the column when it does not parse.
absl::Status ParseColumn(const SqliteStatement& stmt, int col, const std::string& job_id,
                         absl::string_view column, google::protobuf::Message* msg);

// The state and progress of a job, as every write checks them.
struct JobHeader {
  JobState state = JobState::kPending;
  int64_t iterations_done = 0;
  int64_t first_iteration = 0;
};

// The header of job `id`; NotFound when there is none.
absl::StatusOr<JobHeader> LoadHeader(SqliteConnection& c, const std::string& id)
    ABSL_EXCLUSIVE_LOCKS_REQUIRED(c.mu);

// The record in column `record_col` of `stmt`, with the vectors of column
// `vectors_col` (-1: not selected; NULL: not recorded) merged in. DataLoss
// naming the job, the iteration and the column when a blob does not parse
// or holds fields it must not.
absl::StatusOr<v1::IterationRecord> ReadRecord(const SqliteStatement& stmt, int record_col,
                                               int vectors_col, const std::string& id,
                                               int64_t iteration);

// Columns of a job row as GetJob and ListJobs read them (append a WHERE or
// ORDER BY); 9 and 10 are the record and vectors of the job's last
// committed iteration (NULL before the first).
inline constexpr const char kSelectJobs[] =
    "SELECT j.id, j.spec, j.state, j.error, j.iterations_done, j.checkpoint, j.result, "
    "j.created_ms, j.updated_ms, i.record, i.vectors, j.first_iteration, j.forked_from "
    "FROM jobs AS j LEFT JOIN iterations AS i "
    "ON i.job_id = j.id AND i.iteration = j.iterations_done - 1";

// A row of kSelectJobs, checked against the invariants of the schema.
absl::StatusOr<StoredJob> ReadJob(const SqliteStatement& stmt);

// Columns of a job row as ListJobSummaries reads them: kSelectJobs' first
// seven, then the last committed iteration's record (without its vectors).
inline constexpr const char kSelectJobSummaries[] =
    "SELECT j.id, j.spec, j.state, j.error, j.iterations_done, j.checkpoint, j.result, "
    "i.record FROM jobs AS j LEFT JOIN iterations AS i "
    "ON i.job_id = j.id AND i.iteration = j.iterations_done - 1";

// A row of kSelectJobSummaries as SummarizeStoredJob shows it (job_store.h),
// read without decoding the checkpoint's and the result's d-sized vectors:
// the blobs are scanned for their best iterate's iteration and test return
// (and the result's test return) and every other field is skipped. DataLoss
// naming the job and the column when a blob is not a well-formed message.
absl::StatusOr<JobSummary> ReadJobSummary(const SqliteStatement& stmt);

// A batch of a group commit, serialized for the write transaction.
struct EncodedRecord {
  int64_t iteration = 0;
  std::string record;
  std::optional<std::string> vectors;  // nullopt: not recorded (NULL)
};
struct EncodedBatch {
  const std::string* job_id = nullptr;  // into the batch it encodes
  std::vector<EncodedRecord> records;
  std::string next;
};

// Checks what CommitIterations can check without the database (records
// present, `next` continues after the last) and serializes every batch.
// InvalidArgument naming the job otherwise.
absl::StatusOr<std::vector<EncodedBatch>> EncodeBatches(const std::vector<IterationBatch>& batches);

}  // namespace rpgpe

#endif  // RPGPE_SERVER_SQLITE_JOB_ROWS_H_
