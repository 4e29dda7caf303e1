#include "service/job_service.h"

namespace rpgpe {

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
