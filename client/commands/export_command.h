// `rpgpe export JOB [--best | --iteration K] --out FILE`: a job's trained
// policy as a policy file (docs/policy-file.md).
#ifndef RPGPE_CLIENT_COMMANDS_EXPORT_COMMAND_H_
#define RPGPE_CLIENT_COMMANDS_EXPORT_COMMAND_H_

#include <string>

#include "client/remote_flags.h"
#include "service/job_service.h"
#include "service/policy_export.h"

namespace rpgpe {

// Writes the export of job `id` to `path` ("-": standard output) and says
// what it wrote (text or a JSON line on io.out; nothing on io.out for "-").
int ExportCommand(JobService& jobs, const std::string& id, const ExportRequest& request,
                  const std::string& path, const CommandIo& io);

void RegisterExportCommand(CLI::App& app);

}  // namespace rpgpe

#endif  // RPGPE_CLIENT_COMMANDS_EXPORT_COMMAND_H_
