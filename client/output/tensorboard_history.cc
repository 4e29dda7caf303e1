#include "client/output/tensorboard_history.h"

#include <unistd.h>

#include <iostream>
#include <memory>

#include "client/command.h"
#include "client/output/tensorboard.h"

namespace rpgpe {

std::string EventFileHost() {
  char buffer[256] = {};
  if (gethostname(buffer, sizeof(buffer) - 1) != 0 || buffer[0] == '\0') return "localhost";
  return buffer;
}

int HistoryToTensorBoard(JobService& client, const std::string& id, const std::string& dir) {
  const double opened = UnixSecondsNow();
  absl::StatusOr<std::unique_ptr<TensorBoardWriter>> writer =
      TensorBoardWriter::Open(dir, opened, EventFileHost());
  if (!writer.ok()) return ReportError(writer.status(), kExitUsage);
  double elapsed = 0;
  absl::Status written = absl::OkStatus();
  absl::Status status =
      client.StreamHistory(id, RecordScalarFields(), [&](const IterationRecord& record) {
        elapsed += record.seconds;
        written = (*writer)->Write(record, opened + elapsed);
        return written.ok();
      });
  if (!written.ok()) return ReportError(written, kExitUsage);
  if (!status.ok()) return ReportError(status, ExitCodeFor(status));
  if (absl::Status s = (*writer)->Close(); !s.ok()) return ReportError(s, kExitUsage);
  std::cout << (*writer)->path() << std::endl;
  return kExitOk;
}

}  // namespace rpgpe
