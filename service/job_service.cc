#include "service/job_service.h"

#include <optional>
#include <utility>

#include "absl/strings/str_cat.h"

namespace rpgpe {

absl::StatusOr<IterationRecord> JobService::Record(const std::string& id, int64_t iteration) {
  std::optional<IterationRecord> found;
  absl::Status s = StreamHistory(id, {}, [&](const IterationRecord& record) {
    if (record.iteration == iteration) found = record;
    return record.iteration < iteration;
  });
  if (!s.ok() && !(found.has_value() && absl::IsCancelled(s))) return s;
  if (!found.has_value()) {
    return absl::NotFoundError(
        absl::StrCat("job ", id, " has no committed record of iteration ", iteration));
  }
  return *std::move(found);
}

absl::StatusOr<std::vector<IterationRecord>> JobService::History(const std::string& id) {
  std::vector<IterationRecord> records;
  if (absl::Status s = StreamHistory(id, {},
                                     [&records](const IterationRecord& record) {
                                       records.push_back(record);
                                       return true;
                                     });
      !s.ok()) {
    return s;
  }
  return records;
}

}  // namespace rpgpe
