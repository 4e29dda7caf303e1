// The SQLite job store's row codec (sqlite_job_rows.h).
#include "server/sqlite_job_rows.h"

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <optional>
#include <string>
#include <utility>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/string_view.h"
#include "common/names.h"
#include "google/protobuf/io/coded_stream.h"
#include "google/protobuf/wire_format_lite.h"
#include "proto/convert.h"
#include "rpgpe/v1/rpgpe.pb.h"

namespace rpgpe {
namespace {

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

// What ReadJobSummary reads of a serialized TrainerState or JobResult.
struct BlobHead {
  std::optional<BestIterate> best;  // its iteration and test_return only
  double value = 0.0;               // the double field asked for (0 when absent)
};

// Scans the serialized message `bytes` for its BestIterate field
// `best_field` (only that one's iteration, field 1, and test_return, field
// 2) and, when `double_field` > 0, that double field, skipping every other
// field without decoding it. False when `bytes` is not a well-formed
// message.
bool ScanHead(absl::string_view bytes, int best_field, int double_field, BlobHead* head) {
  using google::protobuf::internal::WireFormatLite;
  google::protobuf::io::CodedInputStream in(reinterpret_cast<const uint8_t*>(bytes.data()),
                                            static_cast<int>(bytes.size()));
  while (const uint32_t tag = in.ReadTag()) {
    const int field = WireFormatLite::GetTagFieldNumber(tag);
    const WireFormatLite::WireType type = WireFormatLite::GetTagWireType(tag);
    if (field == best_field && type == WireFormatLite::WIRETYPE_LENGTH_DELIMITED) {
      uint32_t length = 0;
      if (!in.ReadVarint32(&length)) return false;
      // A length past the end would only be capped by PushLimit, and the
      // truncated sub-message would then look complete.
      if (length > static_cast<uint32_t>(std::max(0, in.BytesUntilLimit()))) return false;
      const auto limit = in.PushLimit(static_cast<int>(length));
      BestIterate best;
      while (const uint32_t inner = in.ReadTag()) {
        const int inner_field = WireFormatLite::GetTagFieldNumber(inner);
        const WireFormatLite::WireType inner_type = WireFormatLite::GetTagWireType(inner);
        uint64_t bits = 0;
        if (inner_field == 1 && inner_type == WireFormatLite::WIRETYPE_VARINT) {
          if (!in.ReadVarint64(&bits)) return false;
          best.iteration = static_cast<int64_t>(bits);
        } else if (inner_field == 2 && inner_type == WireFormatLite::WIRETYPE_FIXED64) {
          if (!in.ReadLittleEndian64(&bits)) return false;
          best.test_return = WireFormatLite::DecodeDouble(bits);
        } else if (!WireFormatLite::SkipField(&in, inner)) {
          return false;
        }
      }
      if (!in.ConsumedEntireMessage()) return false;
      in.PopLimit(limit);
      // As BestIterateFromProto: a best with a negative iteration or a
      // non-finite return is none.
      if (best.iteration >= 0 && std::isfinite(best.test_return)) {
        head->best = std::move(best);
      } else {
        head->best.reset();
      }
    } else if (double_field > 0 && field == double_field &&
               type == WireFormatLite::WIRETYPE_FIXED64) {
      uint64_t bits = 0;
      if (!in.ReadLittleEndian64(&bits)) return false;
      head->value = WireFormatLite::DecodeDouble(bits);
    } else if (!WireFormatLite::SkipField(&in, tag)) {
      return false;
    }
  }
  return in.ConsumedEntireMessage();
}

absl::StatusOr<JobState> ReadState(const SqliteStatement& stmt, int col, const std::string& id) {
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

// Column 1 (spec) of a kSelectJobs row into `job`, whose id is set.
absl::Status ReadSpec(const SqliteStatement& stmt, StoredJob& job) {
  v1::JobSpec spec;
  if (absl::Status s = ParseColumn(stmt, 1, job.id, "jobs.spec", &spec); !s.ok()) return s;
  absl::StatusOr<JobSpec> decoded = DecodeJobSpec(spec);
  if (!decoded.ok()) {
    return absl::DataLossError(
        absl::StrCat("job ", job.id, ": column jobs.spec: ", decoded.status().message()));
  }
  job.spec = *std::move(decoded);
  job.name = spec.name();
  return absl::OkStatus();
}

// Columns 0-4 (id, spec, state, error, iterations_done) of a kSelectJobs or
// kSelectJobSummaries row into `job`.
absl::Status ReadJobHead(const SqliteStatement& stmt, StoredJob& job) {
  job.id = stmt.Text(0);
  if (absl::Status s = ReadSpec(stmt, job); !s.ok()) return s;
  absl::StatusOr<JobState> state = ReadState(stmt, 2, job.id);
  if (!state.ok()) return state.status();
  job.state = *state;
  job.error = stmt.Text(3);
  job.iterations_done = stmt.Int64(4);
  if (job.iterations_done < 0) {
    return absl::DataLossError(
        absl::StrCat("job ", job.id, ": column jobs.iterations_done is ", job.iterations_done));
  }
  return absl::OkStatus();
}

// Columns 5 (checkpoint) and 6 (result) of a kSelectJobs row into `job`.
absl::Status ReadCheckpointAndResult(const SqliteStatement& stmt, StoredJob& job) {
  if (!stmt.IsNull(5)) {
    v1::TrainerState checkpoint;
    if (absl::Status s = ParseColumn(stmt, 5, job.id, "jobs.checkpoint", &checkpoint); !s.ok()) {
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
    if (absl::Status s = ParseColumn(stmt, 6, job.id, "jobs.result", &result); !s.ok()) return s;
    job.result = TrainingResultFromProto(result);
  }
  return absl::OkStatus();
}

// The invariants of the schema that relate a job's columns, past
// first_iteration (see sqlite_schema.h): DataLoss naming the job when one
// is broken.
absl::Status CheckJobInvariants(const StoredJob& job) {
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
  return absl::OkStatus();
}

// One batch for EncodeBatches.
absl::Status EncodeBatch(const IterationBatch& batch, EncodedBatch& out) {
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
    return absl::InvalidArgumentError(absl::StrCat("job ", id, ": the state after iteration ", last,
                                                   " must continue at iteration ", last + 1,
                                                   ", not ", batch.next.iteration));
  }
  out.job_id = &id;
  out.records.reserve(batch.records.size());
  for (const IterationRecord& record : batch.records) {
    v1::IterationRecord proto = IterationRecordToProto(record);
    v1::IterationRecord vectors;
    EncodedRecord& e = out.records.emplace_back();
    e.iteration = record.iteration;
    bool serialized = true;
    if (SplitVectors(&proto, &vectors))
      serialized = vectors.SerializeToString(&e.vectors.emplace());
    if (!serialized || !proto.SerializeToString(&e.record)) {
      return absl::InvalidArgumentError(
          absl::StrCat("job ", id, ": iteration ", record.iteration, " does not serialize"));
    }
  }
  if (!TrainerStateToProto(batch.next).SerializeToString(&out.next)) {
    return absl::InvalidArgumentError(
        absl::StrCat("job ", id, ": the state after iteration ", last, " does not serialize"));
  }
  return absl::OkStatus();
}

// Parses column `col`, iterations.`column` of iteration `iteration`, into
// *out. DataLoss when it does not hold a valid record, or when
// `well_formed` refuses it (`problem` says why, e.g. "holds d-sized
// vectors").
absl::Status ParseIterationColumn(const SqliteStatement& stmt, int col, const std::string& id,
                                  int64_t iteration, absl::string_view column,
                                  bool (*well_formed)(const v1::IterationRecord&),
                                  absl::string_view problem, v1::IterationRecord* out) {
  const std::string what = absl::StrCat("iterations.", column, " (iteration ", iteration, ")");
  if (absl::Status s = ParseColumn(stmt, col, id, what, out); !s.ok()) return s;
  if (!well_formed(*out)) {
    return absl::DataLossError(absl::StrCat("job ", id, ": column ", what, " ", problem));
  }
  return absl::OkStatus();
}

}  // namespace

absl::Status JobNotFoundError(const std::string& id) {
  return absl::NotFoundError(absl::StrCat("job '", id, "' not found"));
}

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

absl::Status ParseColumn(const SqliteStatement& stmt, int col, const std::string& job_id,
                         absl::string_view column, google::protobuf::Message* msg) {
  if (!stmt.ParseBlob(col, msg)) {
    return absl::DataLossError(absl::StrCat("job ", job_id, ": column ", column,
                                            " does not hold a valid ", msg->GetTypeName()));
  }
  return absl::OkStatus();
}

absl::StatusOr<JobHeader> LoadHeader(SqliteConnection& c, const std::string& id) {
  absl::StatusOr<SqliteStatement> stmt =
      c.Query("SELECT state, iterations_done, first_iteration FROM jobs WHERE id = ?", id);
  if (!stmt.ok()) return stmt.status();
  absl::StatusOr<bool> row = stmt->Step();
  if (!row.ok()) return row.status();
  if (!*row) return JobNotFoundError(id);
  JobHeader header;
  absl::StatusOr<JobState> state = ReadState(*stmt, 0, id);
  if (!state.ok()) return state.status();
  header.state = *state;
  header.iterations_done = stmt->Int64(1);
  header.first_iteration = stmt->Int64(2);
  return header;
}

absl::StatusOr<v1::IterationRecord> ReadRecord(const SqliteStatement& stmt, int record_col,
                                               int vectors_col, const std::string& id,
                                               int64_t iteration) {
  v1::IterationRecord record;
  if (absl::Status s = ParseIterationColumn(
          stmt, record_col, id, iteration, "record",
          [](const v1::IterationRecord& r) { return !HasVectors(r); }, "holds d-sized vectors",
          &record);
      !s.ok()) {
    return s;
  }
  if (vectors_col >= 0 && !stmt.IsNull(vectors_col)) {
    v1::IterationRecord vectors;
    if (absl::Status s = ParseIterationColumn(
            stmt, vectors_col, id, iteration, "vectors",
            [](const v1::IterationRecord& v) { return OnlyVectors(v); },
            "holds fields other than vectors", &vectors);
        !s.ok()) {
      return s;
    }
    MergeVectors(&vectors, &record);
  }
  return record;
}

absl::StatusOr<StoredJob> ReadJob(const SqliteStatement& stmt) {
  StoredJob job;
  if (absl::Status s = ReadJobHead(stmt, job); !s.ok()) return s;
  if (absl::Status s = ReadCheckpointAndResult(stmt, job); !s.ok()) return s;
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
  if (absl::Status s = CheckJobInvariants(job); !s.ok()) return s;
  return job;
}

absl::StatusOr<JobSummary> ReadJobSummary(const SqliteStatement& stmt) {
  StoredJob job;  // only what the summary reads
  if (absl::Status s = ReadJobHead(stmt, job); !s.ok()) return s;
  // Field numbers of rpgpe.v1.TrainerState (best = 11) and JobResult
  // (test_return = 3, best = 5).
  constexpr int kCheckpointBest = 11, kResultTestReturn = 3, kResultBest = 5;
  const struct {
    int col;
    const char* name;
    int best_field, double_field;
  } blobs[] = {{5, "jobs.checkpoint", kCheckpointBest, 0},
               {6, "jobs.result", kResultBest, kResultTestReturn}};
  for (const auto& blob : blobs) {
    if (stmt.IsNull(blob.col)) continue;
    std::optional<absl::string_view> bytes = stmt.BlobView(blob.col);
    BlobHead head;
    if (!bytes.has_value() || !ScanHead(*bytes, blob.best_field, blob.double_field, &head)) {
      return absl::DataLossError(
          absl::StrCat("job ", job.id, ": column ", blob.name, " does not parse"));
    }
    if (blob.col == 5) {
      job.checkpoint.emplace();
      job.checkpoint->best = std::move(head.best);
    } else {
      job.result.emplace();
      job.result->test_return = head.value;
      job.result->best = std::move(head.best);
    }
  }
  if (!stmt.IsNull(7)) {
    absl::StatusOr<v1::IterationRecord> record =
        ReadRecord(stmt, 7, -1, job.id, job.iterations_done - 1);
    if (!record.ok()) return record.status();
    job.latest.emplace();
    job.latest->mean_return = record->mean_return();
    if (record->has_test_return()) job.latest->test_return = record->test_return();
  }
  return SummarizeStoredJob(job);
}

absl::StatusOr<std::vector<EncodedBatch>> EncodeBatches(
    const std::vector<IterationBatch>& batches) {
  std::vector<EncodedBatch> encoded(batches.size());
  for (size_t b = 0; b < batches.size(); ++b) {
    if (absl::Status s = EncodeBatch(batches[b], encoded[b]); !s.ok()) return s;
  }
  return encoded;
}

}  // namespace rpgpe
