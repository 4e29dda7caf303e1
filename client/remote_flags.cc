#include "client/remote_flags.h"

#include <iostream>
#include <memory>
#include <utility>

#include "absl/status/statusor.h"
#include "client/command.h"

namespace rpgpe {

RemoteFlags::RemoteFlags(CLI::App* app, std::vector<OutputFormat> formats)
    : connection(app), formats(std::move(formats)) {
  MarkGlobalFlag(
      app->add_option("--output", output, OutputFormatHelp(this->formats))->type_name("FORMAT"));
}

int WithClient(const RemoteFlags& flags,
               const std::function<int(JobService&, const CommandIo&)>& body) {
  absl::StatusOr<OutputFormat> format = ParseOutputFormat("--output", flags.output, flags.formats);
  if (!format.ok()) return ReportError(format.status(), kExitUsage);
  absl::StatusOr<std::unique_ptr<CoordinatorClient>> client =
      CoordinatorClient::Connect(flags.connection);
  if (!client.ok()) return ReportError(client.status(), kExitUsage);
  return body(**client, CommandIo{*format, std::cout, std::cerr});
}

int FailCall(const absl::Status& status) { return ReportError(status, ExitCodeFor(status)); }

int FailCall(const absl::Status& status, std::ostream& err) {
  return ReportError(status, ExitCodeFor(status), err);
}

int ReportJob(const absl::StatusOr<Job>& job, const CommandIo& io,
              const std::function<void(const Job&, std::ostream&)>& text) {
  if (!job.ok()) return FailCall(job.status(), io.err);
  if (io.format == OutputFormat::kJson) {
    io.out << JobToJson(*job).dump() << std::endl;
  } else {
    text(*job, io.out);
  }
  return kExitOk;
}

}  // namespace rpgpe
