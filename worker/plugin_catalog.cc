#include "worker/plugin_catalog.h"

#include <sys/wait.h>

#include <chrono>
#include <memory>
#include <optional>
#include <thread>
#include <utility>

#include "absl/status/status.h"
#include "absl/strings/str_cat.h"
#include "common/environment_fingerprint.h"
#include "common/text.h"
#include "proto/convert.h"
#include "rpgpe/v1/rpgpe.pb.h"
#include "worker/plugin_protocol.h"

namespace rpgpe {
namespace {

namespace protocol = plugin_protocol;
using Clock = std::chrono::steady_clock;

// What one describing host gave: an error of the start-up (`error`), or a
// refusal (`refusal`), or the plugin's environment (`info`).
struct Described {
  absl::Status error;
  std::string refusal;
  std::optional<EnvironmentInfo> info;
  std::string hello;  // its 'H' frame
};

// Where in its answer a describing host is.
enum class Stage { kStarting, kLoading, kProbing };

std::string DuringStage(Stage stage) {
  switch (stage) {
    case Stage::kStarting:
      return "before it could load it";
    case Stage::kLoading:
      return "while loading it (its constructors or describe())";
    case Stage::kProbing:
      return "while running its probe rollouts (the fingerprint, at the default parameters)";
  }
  return "";
}

Described DescribeOne(const std::string& path, const PluginCatalogOptions& options) {
  const Clock::time_point deadline = Clock::now() + std::chrono::milliseconds(options.timeout_ms);
  absl::StatusOr<std::unique_ptr<PluginHostProcess>> started =
      PluginHostProcess::Start(options.host, {path}, /*describe=*/true, options.output);
  Described out;
  if (!started.ok()) {
    out.error = started.status();
    return out;
  }
  PluginHostProcess& host = **started;
  const std::string limit =
      options.host.memory_limit_mb > 0
          ? absl::StrCat(", under a memory limit of ", options.host.memory_limit_mb,
                         " MiB (--plugin-memory-limit-mb)")
          : std::string();
  const auto refuse = [&](std::string reason) {
    out.refusal = std::move(reason);
    return std::move(out);
  };
  Stage stage = Stage::kStarting;
  std::optional<EnvironmentInfo> info;
  while (true) {
    char type = 0;
    std::string payload;
    const protocol::ReadOutcome read =
        protocol::ReadFrameBefore(host.socket(), deadline, &type, &payload);
    if (read == protocol::ReadOutcome::kTimeout) {
      host.Stop();
      return refuse(absl::StrCat(
          "it did not ",
          stage == Stage::kProbing ? "finish its probe rollouts (the fingerprint)"
                                   : "load and describe itself",
          " within ", options.timeout_ms, " ms (--plugin-load-timeout-ms); its host was stopped"));
    }
    if (read == protocol::ReadOutcome::kEnd) {
      if (!host.Reap(1000)) host.Stop();
      return refuse(absl::StrCat("its host ", WIFSIGNALED(host.status()) ? "was " : "",
                                 DescribeWaitStatus(host.status()), " ", DuringStage(stage),
                                 limit));
    }
    std::string malformed;
    if (type == protocol::kHello && stage == Stage::kStarting) {
      out.hello = payload;
      stage = Stage::kLoading;
    } else if (type == protocol::kError && stage == Stage::kLoading) {
      out.error = protocol::DecodeStatus(payload);
      return out;
    } else if (type == protocol::kError && stage == Stage::kProbing) {
      return refuse(
          absl::StrCat("its probe rollouts (the fingerprint, at the default "
                       "parameters) failed: ",
                       protocol::DecodeStatus(payload).message()));
    } else if (type == protocol::kLoaded && stage == Stage::kLoading) {
      v1::EnvironmentDescriptor descriptor;
      absl::Status valid = absl::InvalidArgumentError("it does not parse");
      if (descriptor.ParseFromString(payload)) {
        info = EnvironmentInfoFromProto(descriptor);
        valid = ValidateEnvironmentInfo(*info);
      }
      if (valid.ok()) {
        stage = Stage::kProbing;
      } else {
        malformed = absl::StrCat("a descriptor the worker refuses (", valid.message(), ")");
      }
    } else if (type == protocol::kFingerprint && stage == Stage::kProbing) {
      if (!IsFingerprint(payload)) {
        malformed = absl::StrCat("a fingerprint of the wrong form ", QuoteForMessage(payload));
      } else {
        info->fingerprint = payload;
        out.info = std::move(info);
        return out;  // the host exits by itself; ~PluginHostProcess reaps it
      }
    } else {
      malformed = absl::StrCat("a frame of type ", static_cast<int>(type), " out of place");
    }
    if (!malformed.empty()) {
      host.Stop();
      return refuse(absl::StrCat("its host sent ", malformed, " ", DuringStage(stage)));
    }
  }
}

}  // namespace

absl::StatusOr<PluginCatalog> DescribePlugins(const std::vector<std::string>& paths,
                                              const PluginCatalogOptions& options,
                                              const EnvironmentRegistry& registry) {
  std::vector<Described> described(paths.size());
  {
    // One thread per plugin, each alive as long as its host (the host's
    // parent-death signal follows the thread that started it).
    std::vector<std::thread> threads;
    threads.reserve(paths.size());
    for (size_t i = 0; i < paths.size(); ++i) {
      threads.emplace_back([&, i] { described[i] = DescribeOne(paths[i], options); });
    }
    for (std::thread& t : threads) t.join();
  }
  PluginCatalog catalog;
  std::map<std::string, std::string> taken;  // environment name -> plugin
  for (size_t i = 0; i < paths.size(); ++i) {
    Described& d = described[i];
    if (catalog.containment.empty()) catalog.containment = d.hello;
    if (!d.error.ok()) return d.error;
    if (!d.info.has_value()) {
      catalog.refused.push_back({paths[i], d.refusal});
      continue;
    }
    if (registry.Info(d.info->name).ok() || taken.contains(d.info->name)) {
      return absl::AlreadyExistsError(
          absl::StrCat("plugin ", paths[i], ": environment '", d.info->name,
                       "' is already registered (built in, or by another plugin)"));
    }
    taken[d.info->name] = paths[i];
    catalog.accepted.push_back({paths[i], *std::move(d.info)});
  }
  return catalog;
}

std::map<std::string, std::string> RegisterHostedEnvironments(
    const std::vector<AcceptedPlugin>& accepted, EnvironmentRegistry* registry) {
  std::map<std::string, std::string> plugin_of_env;
  for (const AcceptedPlugin& plugin : accepted) {
    const std::string name = plugin.info.name, path = plugin.path;
    registry->Register(
        plugin.info, [name, path](const EnvSpec&) -> absl::StatusOr<std::unique_ptr<Environment>> {
          return absl::FailedPreconditionError(
              absl::StrCat("environment '", name, "' comes from plugin ", path,
                           " and runs in plugin hosts only, not in the worker's process"));
        });
    plugin_of_env[name] = path;
  }
  return plugin_of_env;
}

}  // namespace rpgpe
