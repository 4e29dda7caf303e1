#include "client/commands/export_command.h"

#include <cstdio>
#include <fstream>
#include <iostream>
#include <memory>
#include <optional>
#include <string>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "client/command.h"
#include "client/output/output.h"
#include "common/exported_policy.h"
#include "proto/policy_file.h"

namespace rpgpe {
namespace {

// Writes `text` to `path` whole or not at all: a temporary file beside it,
// then rename.
absl::Status WriteWhole(const std::string& path, const std::string& text) {
  const std::string temporary = path + ".tmp";
  {
    std::ofstream out(temporary, std::ios::binary | std::ios::trunc);
    out << text;
    out.flush();
    if (!out) {
      std::remove(temporary.c_str());
      return absl::FailedPreconditionError(absl::StrCat("--out: cannot write ", path));
    }
  }
  if (std::rename(temporary.c_str(), path.c_str()) != 0) {
    std::remove(temporary.c_str());
    return absl::FailedPreconditionError(absl::StrCat("--out: cannot write ", path));
  }
  return absl::OkStatus();
}

struct ExportOptions {
  explicit ExportOptions(CLI::App* app) : remote(app) {
    app->add_option("id", id, "job id (from `rpgpe submit` or `rpgpe list`)")->required();
    CLI::Option* best_flag =
        app->add_flag("--best", best, "the best test so far instead of the final policy");
    app->add_option("--iteration", iteration,
                    "the distribution iteration K sampled from (a recorded iteration, with its "
                    "vectors; the job's iteration count: what it has now)")
        ->type_name("K")
        ->excludes(best_flag);
    app->add_option("--out", out, "the file to write (- : standard output)")
        ->type_name("FILE")
        ->required();
  }
  RemoteFlags remote;
  std::string id;
  bool best = false;
  std::optional<int64_t> iteration;
  std::string out;
};

int RunExport(const ExportOptions& options) {
  ExportRequest request;
  if (options.best) request.source = ExportSource::kBest;
  if (options.iteration.has_value()) {
    request.source = ExportSource::kIteration;
    request.iteration = *options.iteration;
  }
  return WithClient(options.remote, [&](JobService& jobs, const CommandIo& io) {
    return ExportCommand(jobs, options.id, request, options.out, io);
  });
}

}  // namespace

int ExportCommand(JobService& jobs, const std::string& id, const ExportRequest& request,
                  const std::string& path, const CommandIo& io) {
  absl::StatusOr<ExportedPolicy> policy = ExportPolicy(jobs, id, request);
  if (!policy.ok()) return FailCall(policy.status(), io.err);
  const std::string json = PolicyFileJson(*policy);
  if (path == "-") {
    io.out << json << std::flush;
    return kExitOk;
  }
  if (absl::Status s = WriteWhole(path, json); !s.ok()) return FailCall(s, io.err);
  const std::string source = ExportSourceName(policy->source);
  if (io.format == OutputFormat::kJson) {
    nlohmann::json j;
    j["type"] = "export";
    j["job_id"] = id;
    j["path"] = path;
    j["source"] = source;
    j["iteration"] = policy->iteration;
    j["test_return"] =
        policy->test_return.has_value() ? nlohmann::json(*policy->test_return) : nlohmann::json();
    j["num_params"] = policy->dist.eta.size();
    io.out << j.dump() << std::endl;
  } else {
    io.out << "exported job " << id << " (" << source << ", iteration " << policy->iteration;
    if (policy->test_return.has_value()) {
      io.out << ", test return " << absl::StrFormat("%.6g", *policy->test_return);
    }
    io.out << ") to " << path << ": " << policy->problem.policy.kind
           << " policy, d = " << policy->dist.eta.size() << ", environment "
           << policy->environment.name << " version " << policy->environment.version
           << (policy->environment.fingerprint.empty() ? "" : " " + policy->environment.fingerprint)
           << std::endl;
  }
  return kExitOk;
}

void RegisterExportCommand(CLI::App& app) {
  AddCommand(app, "export",
             "Write a job's trained policy to a self-describing file (docs/policy-file.md): the "
             "final one, --best, or --iteration K",
             &RunExport)
      ->footer(
          "The file (rpgpe.v1.PolicyFile as JSON) holds the policy with everything the "
          "environment supplied written out, eta and tau, the normalizer of observation "
          "normalization, the environment's name, version, fingerprint and action space, and "
          "the job id, seed and iteration. Run it with `rpgpe evaluate --policy-file FILE` or "
          "rpgpe.Policy.load(FILE) in Python. An unfinished job exports the distribution it "
          "samples next.\n");
}

}  // namespace rpgpe
