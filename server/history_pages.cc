#include "server/history_pages.h"

#include <algorithm>
#include <utility>

#include "absl/strings/ascii.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"
#include "common/text.h"

namespace rpgpe {
namespace {

// The d-sized fields of IterationRecord (6d doubles between them).
bool IsVectorField(const std::string& name) {
  return name == "eta" || name == "tau" || name == "eta_next" || name == "tau_next" ||
         name == "direction";
}

// The iteration a page token names: the decimal text of a non-negative
// int64 (what ReadHistoryPage puts in next_page_token).
bool ParsePageToken(const std::string& token, int64_t* iteration) {
  if (token.empty() || token.size() > 19 || !std::all_of(token.begin(), token.end(), [](char c) {
        return absl::ascii_isdigit(static_cast<unsigned char>(c));
      })) {
    return false;
  }
  return absl::SimpleAtoi(token, iteration) && *iteration >= 0;
}

// Checks the read mask's fields into query->mask and query->fields.
absl::Status CheckReadMask(const std::vector<std::string>& mask,
                           const std::vector<std::string>& field_names, HistoryQuery* query) {
  if (mask.empty()) return absl::OkStatus();
  bool vectors = false;
  for (const std::string& path : mask) {
    if (std::find(field_names.begin(), field_names.end(), path) == field_names.end()) {
      return absl::InvalidArgumentError(
          absl::StrCat("read_mask: unknown IterationRecord field ", QuoteForMessage(path),
                       "; accepted: ", absl::StrJoin(field_names, ", ")));
    }
    vectors = vectors || IsVectorField(path);
  }
  query->mask = mask;
  query->mask.push_back("iteration");
  if (!vectors) query->fields = RecordFields::kScalars;
  return absl::OkStatus();
}

// How a page fills: the records so far, their encoded size, and what is
// known of what follows.
struct PageState {
  HistoryPageResult page;
  int64_t next = 0;     // the iteration after the page's last record
  size_t bytes = 0;     // encoded size of page.records
  size_t largest = 0;   // the largest record measured
  bool more = false;    // a record after this page is known to exist
  bool at_end = false;  // the history ended within this page
};

// Records to read next: `chunk`, at most what the page has room for by
// count, and, once a record was measured, about what the byte budget left
// can carry.
int64_t NextRead(const PageState& state, int64_t chunk, int64_t page_size, size_t page_bytes) {
  int64_t want =
      std::min<int64_t>(chunk, page_size - static_cast<int64_t>(state.page.records.size()));
  if (state.largest > 0) {
    const size_t left = state.bytes < page_bytes ? page_bytes - state.bytes : 0;
    want = std::min<int64_t>(want, static_cast<int64_t>(left / state.largest) + 1);
  }
  return want;
}

absl::Status TooLarge(const std::string& job_id, const IterationRecord& record, size_t size,
                      int64_t max_message_bytes) {
  return absl::ResourceExhaustedError(absl::StrCat(
      "job ", job_id, ": iteration ", record.iteration, " encodes to ", size,
      " bytes, more than the server's max message size of ", max_message_bytes,
      " bytes; ask for fewer fields with read_mask (e.g. without eta, tau, eta_next, tau_next "
      "and direction)"));
}

// Adds what `records` can to the page; stops at the first record that
// starts the next page (state->more).
absl::Status Fill(const std::string& job_id, std::vector<IterationRecord>& records,
                  const RecordMeasure& measure, const HistoryPageLimits& limits, PageState* state) {
  for (IterationRecord& record : records) {
    const size_t size = measure(record);
    state->largest = std::max(state->largest, size);
    if (!state->page.records.empty() && state->bytes + size > limits.page_bytes) {
      state->more = true;  // this record starts the next page
      break;
    }
    // A first record over the budget goes alone, if the reply can carry it
    // (its length prefix and the token take a few dozen bytes more).
    if (static_cast<int64_t>(size) + 64 > limits.max_message_bytes) {
      return TooLarge(job_id, record, size, limits.max_message_bytes);
    }
    state->bytes += size;
    state->next = record.iteration + 1;
    state->page.records.push_back(std::move(record));
  }
  return absl::OkStatus();
}

}  // namespace

absl::StatusOr<HistoryQuery> CheckHistoryQuery(const HistoryRequest& request,
                                               const std::vector<std::string>& field_names) {
  if (request.from_iteration < 0) {
    return absl::InvalidArgumentError(
        absl::StrCat("from_iteration: must be >= 0, got ", request.from_iteration));
  }
  if (request.page_size < 0 || request.page_size > kHistoryMaxPageSize) {
    return absl::InvalidArgumentError(absl::StrCat(
        "page_size: must be in [0, ", kHistoryMaxPageSize, "] (0: the server default, ",
        kHistoryDefaultPageSize, "), got ", request.page_size));
  }
  HistoryQuery query;
  query.from = request.from_iteration;
  if (!request.page_token.empty() && !ParsePageToken(request.page_token, &query.from)) {
    return absl::InvalidArgumentError(
        absl::StrCat("page_token: ", QuoteForMessage(request.page_token),
                     " is not a token GetHistory returned (next_page_token)"));
  }
  query.page_size = request.page_size == 0 ? kHistoryDefaultPageSize : request.page_size;
  if (absl::Status mask = CheckReadMask(request.mask, field_names, &query); !mask.ok()) {
    return mask;
  }
  return query;
}

absl::StatusOr<HistoryPageResult> ReadHistoryPage(const std::string& job_id,
                                                  const HistoryQuery& query,
                                                  const HistorySource& source,
                                                  const RecordMeasure& measure,
                                                  const HistoryPageLimits& limits) {
  PageState state;
  state.next = query.from;
  // Reads in growing chunks (1, 2, 4, ... records), each no larger than the
  // byte budget left divided by the largest record seen.
  for (int64_t chunk = 1; static_cast<int64_t>(state.page.records.size()) < query.page_size &&
                          !state.more && !state.at_end;
       chunk *= 2) {
    const int64_t want = NextRead(state, chunk, query.page_size, limits.page_bytes);
    absl::StatusOr<std::vector<IterationRecord>> records =
        source(job_id, state.next, want, query.fields);
    if (!records.ok()) return records.status();
    if (absl::Status filled = Fill(job_id, *records, measure, limits, &state); !filled.ok()) {
      return filled;
    }
    if (!state.more && static_cast<int64_t>(records->size()) < want) state.at_end = true;
  }
  if (!state.more && !state.at_end) {
    // The page is full: is there a record after it? (The scalars only.)
    absl::StatusOr<std::vector<IterationRecord>> probe =
        source(job_id, state.next, 1, RecordFields::kScalars);
    if (!probe.ok()) return probe.status();
    state.more = !probe->empty();
  }
  if (state.more) state.page.next_page_token = absl::StrCat(state.next);
  return std::move(state.page);
}

}  // namespace rpgpe
