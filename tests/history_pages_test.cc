// GetHistory's pager (server/history_pages.h) on a fake history: the checks
// of a request (page_size bounds, page tokens, read masks), pages by count
// and by encoded size, the growing reads, the probe for a next record, and
// a record too large for any reply.
#include "server/history_pages.h"

#include <cstdint>
#include <map>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/strings/str_cat.h"
#include "gmock/gmock.h"
#include "gtest/gtest.h"

namespace rpgpe {
namespace history_pages_test {
namespace {

using ::testing::ElementsAre;
using ::testing::HasSubstr;
using ::testing::IsEmpty;

const std::vector<std::string>& FieldNames() {
  static const std::vector<std::string> names = {"iteration", "mean_return", "eta", "tau"};
  return names;
}

struct Read {
  int64_t from = 0;
  int64_t max_records = 0;
  RecordFields fields = RecordFields::kAll;
};

// Iterations 0 .. size-1; each weighs `bytes` unless `sizes` says otherwise.
class FakeHistory {
 public:
  explicit FakeHistory(int64_t size, size_t bytes = 100) : size_(size), bytes_(bytes) {}

  HistorySource source() {
    return [this](const std::string& job_id, int64_t from, int64_t max_records,
                  RecordFields fields) -> absl::StatusOr<std::vector<IterationRecord>> {
      if (job_id != "job-1") return absl::NotFoundError("no job " + job_id);
      reads.push_back({from, max_records, fields});
      std::vector<IterationRecord> records;
      for (int64_t i = from; i < size_ && i < from + max_records; ++i) {
        IterationRecord record;
        record.iteration = i;
        records.push_back(record);
      }
      return records;
    };
  }
  RecordMeasure measure() {
    return [this](const IterationRecord& record) {
      measured.push_back(record.iteration);
      auto it = sizes.find(record.iteration);
      return it == sizes.end() ? bytes_ : it->second;
    };
  }

  std::map<int64_t, size_t> sizes;
  std::vector<Read> reads;
  std::vector<int64_t> measured;

 private:
  const int64_t size_;
  const size_t bytes_;
};

HistoryQuery Query(int64_t from, int64_t page_size) {
  HistoryQuery query;
  query.from = from;
  query.page_size = page_size;
  return query;
}

std::vector<int64_t> Iterations(const HistoryPageResult& page) {
  std::vector<int64_t> out;
  for (const IterationRecord& r : page.records) out.push_back(r.iteration);
  return out;
}

absl::StatusOr<HistoryPageResult> ReadPage(FakeHistory& history, const HistoryQuery& query,
                                           HistoryPageLimits limits = {}) {
  return ReadHistoryPage("job-1", query, history.source(), history.measure(), limits);
}

// ------------------------------------------------------------ the request's checks

TEST(CheckHistoryQuery, DefaultsToAThousandRecordsFromTheAskedIterationWithEveryField) {
  HistoryRequest request;
  request.from_iteration = 7;
  absl::StatusOr<HistoryQuery> query = CheckHistoryQuery(request, FieldNames());
  ASSERT_TRUE(query.ok()) << query.status();
  EXPECT_EQ(query->from, 7);
  EXPECT_EQ(query->page_size, kHistoryDefaultPageSize);
  EXPECT_THAT(query->mask, IsEmpty());
  EXPECT_EQ(query->fields, RecordFields::kAll);
}

TEST(CheckHistoryQuery, RefusesANegativeFromIterationAndAPageSizeOutOfRange) {
  HistoryRequest request;
  request.from_iteration = -1;
  EXPECT_EQ(CheckHistoryQuery(request, FieldNames()).status(),
            absl::InvalidArgumentError("from_iteration: must be >= 0, got -1"));
  request.from_iteration = 0;
  for (int32_t size : {-1, kHistoryMaxPageSize + 1}) {
    request.page_size = size;
    EXPECT_EQ(CheckHistoryQuery(request, FieldNames()).status(),
              absl::InvalidArgumentError(absl::StrCat(
                  "page_size: must be in [0, 10000] (0: the server default, 1000), got ", size)));
  }
  request.page_size = kHistoryMaxPageSize;
  EXPECT_TRUE(CheckHistoryQuery(request, FieldNames()).ok());
}

TEST(CheckHistoryQuery, APageTokenOverridesFromIterationAndMustBeOneGetHistoryReturned) {
  HistoryRequest request;
  request.from_iteration = 3;
  request.page_token = "120";
  absl::StatusOr<HistoryQuery> query = CheckHistoryQuery(request, FieldNames());
  ASSERT_TRUE(query.ok()) << query.status();
  EXPECT_EQ(query->from, 120);
  for (const char* bad : {"abc", "-1", "1.5", " 7", "99999999999999999999"}) {
    request.page_token = bad;
    absl::Status status = CheckHistoryQuery(request, FieldNames()).status();
    EXPECT_EQ(status.code(), absl::StatusCode::kInvalidArgument) << bad;
    EXPECT_THAT(status.message(), HasSubstr("is not a token GetHistory returned")) << bad;
    EXPECT_THAT(status.message(), HasSubstr("page_token: ")) << bad;
  }
}

TEST(CheckHistoryQuery, AReadMaskNamesKnownFieldsAndAlwaysGetsTheIteration) {
  HistoryRequest request;
  request.mask = {"mean_return"};
  absl::StatusOr<HistoryQuery> scalars = CheckHistoryQuery(request, FieldNames());
  ASSERT_TRUE(scalars.ok()) << scalars.status();
  EXPECT_THAT(scalars->mask, ElementsAre("mean_return", "iteration"));
  EXPECT_EQ(scalars->fields, RecordFields::kScalars);  // no d-sized field: the store skips them

  request.mask = {"mean_return", "eta"};
  absl::StatusOr<HistoryQuery> vectors = CheckHistoryQuery(request, FieldNames());
  ASSERT_TRUE(vectors.ok()) << vectors.status();
  EXPECT_EQ(vectors->fields, RecordFields::kAll);

  request.mask = {"mean_return", "bogus"};
  EXPECT_EQ(CheckHistoryQuery(request, FieldNames()).status(),
            absl::InvalidArgumentError("read_mask: unknown IterationRecord field 'bogus'; "
                                       "accepted: iteration, mean_return, eta, tau"));
}

// ------------------------------------------------------------ pages

TEST(ReadHistoryPage, AShortHistoryIsOnePageWithoutATokenAndNoProbe) {
  FakeHistory history(5);
  absl::StatusOr<HistoryPageResult> page = ReadPage(history, Query(0, 10));
  ASSERT_TRUE(page.ok()) << page.status();
  EXPECT_THAT(Iterations(*page), ElementsAre(0, 1, 2, 3, 4));
  EXPECT_EQ(page->next_page_token, "");
  // Reads of 1, 2, then 4 (only 2 left): the last came back short, so no probe.
  ASSERT_EQ(history.reads.size(), 3u);
  EXPECT_EQ(history.reads[2].from, 3);
  EXPECT_EQ(history.reads[2].max_records, 4);
}

TEST(ReadHistoryPage, AFullPageReadsInGrowingChunksThenProbesTheScalarsOfTheNextRecord) {
  FakeHistory history(2'500);
  absl::StatusOr<HistoryPageResult> page = ReadPage(history, Query(0, kHistoryDefaultPageSize));
  ASSERT_TRUE(page.ok()) << page.status();
  ASSERT_EQ(page->records.size(), 1'000u);
  EXPECT_EQ(page->records.back().iteration, 999);
  EXPECT_EQ(page->next_page_token, "1000");
  std::vector<int64_t> chunks;
  for (const Read& r : history.reads) chunks.push_back(r.max_records);
  EXPECT_THAT(chunks, ElementsAre(1, 2, 4, 8, 16, 32, 64, 128, 256, 489, 1));
  EXPECT_EQ(history.reads.back().from, 1'000);
  EXPECT_EQ(history.reads.back().fields, RecordFields::kScalars);
}

TEST(ReadHistoryPage, AFullPageAtTheEndOfTheHistoryHasNoToken) {
  FakeHistory history(4);
  absl::StatusOr<HistoryPageResult> page = ReadPage(history, Query(0, 4));
  ASSERT_TRUE(page.ok()) << page.status();
  EXPECT_THAT(Iterations(*page), ElementsAre(0, 1, 2, 3));
  EXPECT_EQ(page->next_page_token, "");
  EXPECT_EQ(history.reads.back().from, 4);  // the probe found nothing
}

TEST(ReadHistoryPage, TheTokenResumesWhereThePageEnded) {
  FakeHistory history(10);
  absl::StatusOr<HistoryPageResult> first = ReadPage(history, Query(0, 3));
  ASSERT_TRUE(first.ok()) << first.status();
  ASSERT_EQ(first->next_page_token, "3");
  HistoryRequest request;
  request.page_size = 3;
  request.page_token = first->next_page_token;
  absl::StatusOr<HistoryQuery> query = CheckHistoryQuery(request, FieldNames());
  ASSERT_TRUE(query.ok()) << query.status();
  absl::StatusOr<HistoryPageResult> second = ReadPage(history, *query);
  ASSERT_TRUE(second.ok()) << second.status();
  EXPECT_THAT(Iterations(*second), ElementsAre(3, 4, 5));
  EXPECT_EQ(second->next_page_token, "6");
}

TEST(ReadHistoryPage, ThePageEndsBeforeTheRecordThatWouldTakeItOverTheByteBudget) {
  FakeHistory history(100, /*bytes=*/300);
  HistoryPageLimits limits;
  limits.page_bytes = 1'000;
  absl::StatusOr<HistoryPageResult> page = ReadPage(history, Query(0, 50), limits);
  ASSERT_TRUE(page.ok()) << page.status();
  EXPECT_THAT(Iterations(*page), ElementsAre(0, 1, 2));  // 900 bytes; a fourth makes 1200
  EXPECT_EQ(page->next_page_token, "3");
  // Reads stay near what the budget can carry: 1, 2, then (1000 - 900) / 300 + 1.
  std::vector<int64_t> chunks;
  for (const Read& r : history.reads) chunks.push_back(r.max_records);
  EXPECT_THAT(chunks, ElementsAre(1, 2, 1));
  // Each record was measured once, in order; the page is a prefix of them.
  EXPECT_THAT(history.measured, ElementsAre(0, 1, 2, 3));
}

TEST(ReadHistoryPage, AFirstRecordOverTheBudgetGoesAlone) {
  FakeHistory history(10, /*bytes=*/100);
  history.sizes[0] = 1'500;
  HistoryPageLimits limits;
  limits.page_bytes = 1'000;
  absl::StatusOr<HistoryPageResult> page = ReadPage(history, Query(0, 50), limits);
  ASSERT_TRUE(page.ok()) << page.status();
  EXPECT_THAT(Iterations(*page), ElementsAre(0));
  EXPECT_EQ(page->next_page_token, "1");
}

TEST(ReadHistoryPage, ARecordNoReplyCanCarryIsResourceExhausted) {
  FakeHistory history(10, /*bytes=*/100);
  history.sizes[2] = 950;
  HistoryPageLimits limits;
  limits.max_message_bytes = 1'000;  // 950 bytes and the length prefix and token do not fit
  limits.page_bytes = 900;
  absl::StatusOr<HistoryPageResult> first = ReadPage(history, Query(0, 50), limits);
  ASSERT_TRUE(first.ok()) << first.status();
  EXPECT_THAT(Iterations(*first), ElementsAre(0, 1));  // iteration 2 starts the next page
  absl::StatusOr<HistoryPageResult> second = ReadPage(history, Query(2, 50), limits);
  EXPECT_EQ(second.status().code(), absl::StatusCode::kResourceExhausted);
  EXPECT_THAT(second.status().message(),
              HasSubstr("job job-1: iteration 2 encodes to 950 bytes, more than the server's max "
                        "message size of 1000 bytes; ask for fewer fields with read_mask"));
}

TEST(ReadHistoryPage, TheSourcesErrorComesBackAsItIs) {
  FakeHistory history(10);
  absl::StatusOr<HistoryPageResult> page =
      ReadHistoryPage("job-2", Query(0, 5), history.source(), history.measure(), {});
  EXPECT_EQ(page.status(), absl::NotFoundError("no job job-2"));
}

TEST(ReadHistoryPage, TheSourceReadsWhatTheQueryAsksFor) {
  FakeHistory history(3);
  HistoryQuery query = Query(1, 5);
  query.fields = RecordFields::kScalars;
  ASSERT_TRUE(ReadPage(history, query).ok());
  EXPECT_EQ(history.reads.front().from, 1);
  EXPECT_EQ(history.reads.front().fields, RecordFields::kScalars);
}

}  // namespace
}  // namespace history_pages_test
}  // namespace rpgpe
