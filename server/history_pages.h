// GetHistory's paging on domain types: which records of a job's history go
// on one page, and the token of the next page.
//
// Two steps. CheckHistoryQuery validates what a request asks for (the
// first iteration, the page size, the page token, the fields of a read
// mask) and resolves it; ReadHistoryPage then reads the page from a
// HistorySource (JobManager::HistoryPage in the coordinator) in growing
// chunks (1, 2, 4, ... records), each no larger than the byte budget left
// divided by the largest record seen, so that a job with large records is
// not read far past what the page can carry. A page ends after page_size
// records, at the end of the history, or before the record that would take
// it over page_bytes (a first record over the budget goes alone, if a reply
// can carry it). When a full page ends, one more record (its scalars) is
// probed for: next_page_token is set only when a record follows.
//
// What a record weighs on the wire is the proto layer's to say: the caller
// passes a RecordMeasure (coordinator_service.cc: the encoded size of the
// record's proto under the read mask).
//
//   absl::StatusOr<HistoryQuery> query = CheckHistoryQuery(request, names);
//   if (!query.ok()) return query.status();
//   absl::StatusOr<HistoryPageResult> page = ReadHistoryPage(
//       job_id, *query, source, measure, HistoryPageLimits{max_message_bytes});
//
// Thread safety: the functions keep no state; the source and the measure
// are called on the caller's thread only.
#ifndef RPGPE_SERVER_HISTORY_PAGES_H_
#define RPGPE_SERVER_HISTORY_PAGES_H_

#include <cstddef>
#include <cstdint>
#include <functional>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "common/trainer.h"
#include "server/job_store.h"

namespace rpgpe {

// Records per page by default and at most, and the encoded size of the
// records after which a page ends (well under gRPC's default 4 MiB receive
// limit).
inline constexpr int32_t kHistoryDefaultPageSize = 1000;
inline constexpr int32_t kHistoryMaxPageSize = 10000;
inline constexpr size_t kHistoryPageBytes = size_t{2} << 20;

// What a GetHistory request asks for, as it came.
struct HistoryRequest {
  int64_t from_iteration = 0;
  int32_t page_size = 0;          // 0: kHistoryDefaultPageSize
  std::string page_token;         // "" or a next_page_token; overrides from_iteration
  std::vector<std::string> mask;  // IterationRecord field names; empty: every field
};

// A checked request.
struct HistoryQuery {
  int64_t from = 0;       // the first iteration of the page
  int64_t page_size = 0;  // in [1, kHistoryMaxPageSize]
  // The read mask's fields, "iteration" added (the records say which
  // iteration they are); empty: every field.
  std::vector<std::string> mask;
  // What the source must read: kScalars when the mask names no d-sized
  // field (eta, tau, eta_next, tau_next, direction).
  RecordFields fields = RecordFields::kAll;
};

// At most `max_records` records of job `job_id` from iteration `from` on,
// in order, with `fields`; fewer only at the end of its history. Errors
// (NotFound for an unknown job, ...) are returned by ReadHistoryPage as
// they are.
using HistorySource = std::function<absl::StatusOr<std::vector<IterationRecord>>(
    const std::string& job_id, int64_t from, int64_t max_records, RecordFields fields)>;

// The encoded size of `record` under the query's mask. ReadHistoryPage
// calls it once per record it considers, in iteration order, and the page
// is a prefix of those records (only the last one measured may be left
// out), so a measure may keep each encoding for the reply.
using RecordMeasure = std::function<size_t(const IterationRecord& record)>;

struct HistoryPageLimits {
  int64_t max_message_bytes = 64 << 20;   // the largest reply the server may send
  size_t page_bytes = kHistoryPageBytes;  // a page ends before a record that takes it over this
};

struct HistoryPageResult {
  std::vector<IterationRecord> records;
  std::string next_page_token;  // "" when no record follows
};

// Checks `request` against the fields a mask may name (`field_names`:
// IterationRecord's, in the wire format's order). InvalidArgument naming
// the field and what it accepts: from_iteration < 0, page_size outside
// [0, kHistoryMaxPageSize], a page_token GetHistory did not return, an
// unknown read_mask field.
absl::StatusOr<HistoryQuery> CheckHistoryQuery(const HistoryRequest& request,
                                               const std::vector<std::string>& field_names);

// One page of job `job_id`'s history for `query`. The source's errors as
// they are; ResourceExhausted when a record alone is larger than
// limits.max_message_bytes allows (naming the iteration, its size and the
// read_mask way out).
absl::StatusOr<HistoryPageResult> ReadHistoryPage(const std::string& job_id,
                                                  const HistoryQuery& query,
                                                  const HistorySource& source,
                                                  const RecordMeasure& measure,
                                                  const HistoryPageLimits& limits);

}  // namespace rpgpe

#endif  // RPGPE_SERVER_HISTORY_PAGES_H_
