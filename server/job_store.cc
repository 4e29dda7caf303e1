// What every JobStore shares (job_store.h): the fenced error. The SQLite
// implementation is sqlite_job_store.cc.
#include "server/job_store.h"

#include "absl/status/status.h"
#include "absl/strings/cord.h"
#include "absl/strings/string_view.h"

namespace rpgpe {

absl::Status StoreFencedError(absl::string_view message) {
  absl::Status status = absl::FailedPreconditionError(message);
  status.SetPayload(kStoreFencedPayload, absl::Cord("fenced"));
  return status;
}

bool IsStoreFenced(const absl::Status& status) {
  return status.code() == absl::StatusCode::kFailedPrecondition &&
         status.GetPayload(kStoreFencedPayload).has_value();
}

}  // namespace rpgpe
