#include "common/env_plugin_loader.h"

#include <dlfcn.h>
#include <sys/stat.h>

#include <algorithm>
#include <cmath>
#include <limits>
#include <memory>
#include <utility>
#include <vector>

#include "absl/status/status.h"
#include "absl/strings/str_cat.h"
#include "common/random.h"
#include "rpgpe/env_plugin.h"

namespace rpgpe {
namespace {

constexpr size_t kErrorBytes = 1024;

// The rng table handed to a plugin: its context is the rollout's stream.
uint64_t RngNextU64(void* context) { return static_cast<RandomStream*>(context)->NextU64(); }
double RngUniform(void* context) { return static_cast<RandomStream*>(context)->Uniform(); }
double RngNormal(void* context) { return static_cast<RandomStream*>(context)->Normal(); }

rpgpe_rng BindRng(RandomStream& rng) {
  return rpgpe_rng{&rng, &RngNextU64, &RngUniform, &RngNormal};
}

// A plugin's message, bounded and terminated whatever the plugin wrote.
std::string MessageOf(char* buffer) {
  buffer[kErrorBytes - 1] = '\0';
  return buffer[0] == '\0' ? std::string("(no message)") : std::string(buffer);
}

// One plugin instance as an Environment. A failed reset or step (an error
// code) fills the state with NaN, so that RolloutRunner fails the rollout
// as for any non-finite state, with the plugin's message as ErrorDetail.
class PluginEnvironment : public Environment {
 public:
  PluginEnvironment(const rpgpe_env_plugin* plugin, rpgpe_env_instance* instance, int state_dim,
                    int action_dim)
      : plugin_(plugin), instance_(instance), state_dim_(state_dim), action_dim_(action_dim) {}
  ~PluginEnvironment() override { plugin_->destroy(instance_); }

  int state_dim() const override { return state_dim_; }
  int action_dim() const override { return action_dim_; }

  void Reset(RandomStream& rng, Eigen::VectorXd* state) override {
    const rpgpe_rng bound = BindRng(rng);
    error_[0] = '\0';
    if (plugin_->reset(instance_, &bound, state->data(), error_, kErrorBytes) != RPGPE_ENV_OK) {
      Fail("reset", state);
    } else {
      detail_.clear();
    }
  }

  StepOutcome Step(const Eigen::VectorXd& action, RandomStream& rng,
                   Eigen::VectorXd* state) override {
    const rpgpe_rng bound = BindRng(rng);
    double reward = 0.0;
    int32_t done = 0;
    error_[0] = '\0';
    if (plugin_->step(instance_, action.data(), &bound, state->data(), &reward, &done, error_,
                      kErrorBytes) != RPGPE_ENV_OK) {
      Fail("step", state);
      return {.reward = std::numeric_limits<double>::quiet_NaN(), .done = true};
    }
    return {.reward = reward, .done = done != 0};
  }

  std::string ErrorDetail() const override { return detail_; }

 private:
  void Fail(const char* what, Eigen::VectorXd* state) {
    state->setConstant(std::numeric_limits<double>::quiet_NaN());
    detail_ = absl::StrCat("the plugin's ", what, " failed: ", MessageOf(error_));
  }

  const rpgpe_env_plugin* const plugin_;
  rpgpe_env_instance* const instance_;
  const int state_dim_, action_dim_;
  char error_[kErrorBytes];
  std::string detail_;
};

std::string Text(const char* s) { return s == nullptr ? std::string() : std::string(s); }

// The oldest plugin ABI this rpgpe still loads (env_plugin.h's versions).
constexpr uint32_t kOldestAbiVersion = 1;

// The descriptor of a plugin of ABI `abi_version` as an EnvironmentInfo
// (parameters sorted by name): a version-1 descriptor ends at
// observation_high, so the action space is read only from version 2 on.
// InvalidArgument for what cannot even be read (null arrays).
absl::StatusOr<EnvironmentInfo> InfoFromDescriptor(const rpgpe_env_descriptor& d,
                                                   uint32_t abi_version) {
  EnvironmentInfo info;
  if (d.name == nullptr) return absl::InvalidArgumentError("descriptor: name is null");
  info.name = d.name;
  info.version = Text(d.version);
  info.description = Text(d.description);
  info.state_dim = d.state_dim;
  info.action_dim = d.action_dim;
  info.defaults.horizon = d.default_horizon;
  info.defaults.discount = d.default_discount;
  info.defaults.features = "identity";
  info.defaults.bias = false;
  if (d.num_params < 0 || d.num_params > 256) {
    return absl::InvalidArgumentError(
        absl::StrCat("descriptor: num_params must be in [0, 256], got ", d.num_params));
  }
  if (d.num_params > 0 && d.params == nullptr) {
    return absl::InvalidArgumentError("descriptor: params is null but num_params > 0");
  }
  for (int32_t i = 0; i < d.num_params; ++i) {
    const rpgpe_param_spec& p = d.params[i];
    if (p.name == nullptr) {
      return absl::InvalidArgumentError(absl::StrCat("descriptor: params[", i, "].name is null"));
    }
    info.params.push_back({.name = p.name,
                           .default_value = p.default_value,
                           .min = p.min,
                           .max = p.max,
                           .min_exclusive = p.min_exclusive != 0,
                           .max_exclusive = p.max_exclusive != 0,
                           .doc = Text(p.doc)});
  }
  std::sort(info.params.begin(), info.params.end(),
            [](const EnvParam& a, const EnvParam& b) { return a.name < b.name; });
  if ((d.observation_low == nullptr) != (d.observation_high == nullptr)) {
    return absl::InvalidArgumentError(
        "descriptor: observation_low and observation_high must both be set, or neither");
  }
  if (d.observation_low != nullptr && d.state_dim >= 1 && d.state_dim <= kMaxEnvDim) {
    info.observation_low.assign(d.observation_low, d.observation_low + d.state_dim);
    info.observation_high.assign(d.observation_high, d.observation_high + d.state_dim);
    for (int i = 0; i < d.state_dim; ++i) {
      if (std::isnan(info.observation_low[i]) || std::isnan(info.observation_high[i]) ||
          info.observation_low[i] > info.observation_high[i]) {
        return absl::InvalidArgumentError(
            absl::StrCat("descriptor: observation bounds of state dimension ", i,
                         " must be ordered numbers (an infinity is no bound)"));
      }
    }
  }
  if (abi_version < 2) return info;
  if ((d.action_low == nullptr) != (d.action_high == nullptr)) {
    return absl::InvalidArgumentError(
        "descriptor: action_low and action_high must both be set, or neither");
  }
  if (d.action_low != nullptr && d.action_dim >= 1 && d.action_dim <= kMaxEnvDim) {
    info.action_low.assign(d.action_low, d.action_low + d.action_dim);
    info.action_high.assign(d.action_high, d.action_high + d.action_dim);
  }
  info.discrete_actions = d.discrete_actions;
  return info;
}

}  // namespace

uint32_t EnvironmentPluginAbiVersion() { return RPGPE_ENV_PLUGIN_ABI_VERSION; }

absl::Status LoadEnvironmentPlugin(const std::string& path, EnvironmentRegistry* registry,
                                   std::string* env_name) {
  const auto error = [&path](absl::string_view what) {
    return absl::InvalidArgumentError(absl::StrCat("plugin ", path, ": ", what));
  };
  struct stat st;
  if (path.empty() || ::stat(path.c_str(), &st) != 0) {
    return absl::NotFoundError(absl::StrCat("plugin ", path, ": no such file"));
  }
  // A path without a slash would make dlopen search the library path.
  const std::string open_path = path.find('/') == std::string::npos ? "./" + path : path;
  void* handle = ::dlopen(open_path.c_str(), RTLD_NOW | RTLD_LOCAL);
  if (handle == nullptr) {
    const char* why = ::dlerror();
    return error(absl::StrCat("cannot load: ", why == nullptr ? "unknown dlopen error" : why));
  }
  // Never dlclose: the registry's factory and every instance use its code.
  using Entry = const rpgpe_env_plugin* (*)();
  auto entry = reinterpret_cast<Entry>(::dlsym(handle, RPGPE_ENV_PLUGIN_ENTRY_NAME));
  if (entry == nullptr) {
    return error(absl::StrCat("does not export ", RPGPE_ENV_PLUGIN_ENTRY_NAME,
                              " (not an rpgpe environment plugin?)"));
  }
  const rpgpe_env_plugin* plugin = entry();
  if (plugin == nullptr) return error(absl::StrCat(RPGPE_ENV_PLUGIN_ENTRY_NAME, " returned null"));
  if (plugin->abi_version < kOldestAbiVersion ||
      plugin->abi_version > RPGPE_ENV_PLUGIN_ABI_VERSION) {
    return error(absl::StrCat("built for plugin ABI version ", plugin->abi_version,
                              ", but this rpgpe speaks version ", kOldestAbiVersion, " to ",
                              RPGPE_ENV_PLUGIN_ABI_VERSION,
                              " (rebuild it with this rpgpe's rpgpe/env_plugin.h)"));
  }
  if (plugin->describe == nullptr || plugin->create == nullptr || plugin->reset == nullptr ||
      plugin->step == nullptr || plugin->destroy == nullptr) {
    return error("a function of its table (describe, create, reset, step, destroy) is null");
  }
  const rpgpe_env_descriptor* descriptor = plugin->describe();
  if (descriptor == nullptr) return error("describe() returned null");
  absl::StatusOr<EnvironmentInfo> info = InfoFromDescriptor(*descriptor, plugin->abi_version);
  if (!info.ok()) return error(info.status().message());
  // The optional reward range (env_plugin.h): absent, no range.
  using RangeEntry = const rpgpe_env_reward_range* (*)();
  if (auto range_entry =
          reinterpret_cast<RangeEntry>(::dlsym(handle, RPGPE_ENV_PLUGIN_REWARD_RANGE_NAME));
      range_entry != nullptr) {
    const rpgpe_env_reward_range* range = range_entry();
    if (range == nullptr) {
      return error(absl::StrCat(RPGPE_ENV_PLUGIN_REWARD_RANGE_NAME, " returned null"));
    }
    info->reward_min = range->min;
    info->reward_max = range->max;
  }
  if (absl::Status s = ValidateEnvironmentInfo(*info); !s.ok()) {
    return error(absl::StrCat("invalid descriptor: ", s.message()));
  }
  if (registry->Info(info->name).ok()) {
    return absl::AlreadyExistsError(
        absl::StrCat("plugin ", path, ": environment '", info->name,
                     "' is already registered (built in, or by another plugin)"));
  }
  if (env_name != nullptr) *env_name = info->name;
  const int state_dim = info->state_dim, action_dim = info->action_dim;
  registry->Register(
      *std::move(info),
      [plugin, path, state_dim,
       action_dim](const EnvSpec& spec) -> absl::StatusOr<std::unique_ptr<Environment>> {
        // The registry passes every parameter of the schema, resolved.
        std::vector<const char*> names;
        std::vector<double> values;
        names.reserve(spec.params.size());
        values.reserve(spec.params.size());
        for (const auto& [name, value] : spec.params) {
          names.push_back(name.c_str());
          values.push_back(value);
        }
        char message[kErrorBytes];
        message[0] = '\0';
        rpgpe_env_instance* instance = nullptr;
        const int code = plugin->create(static_cast<int32_t>(names.size()), names.data(),
                                        values.data(), &instance, message, kErrorBytes);
        if (code != RPGPE_ENV_OK || instance == nullptr) {
          const std::string text = absl::StrCat(
              "env.params: environment '", spec.name, "' (plugin ", path,
              ") refused its parameters: ",
              code == RPGPE_ENV_OK ? "create() returned no instance" : MessageOf(message));
          if (code == RPGPE_ENV_BAD_PARAMETER) return absl::InvalidArgumentError(text);
          return absl::FailedPreconditionError(text);
        }
        return std::make_unique<PluginEnvironment>(plugin, instance, state_dim, action_dim);
      });
  return absl::OkStatus();
}

absl::Status LoadEnvironmentPlugins(const std::vector<std::string>& paths,
                                    EnvironmentRegistry* registry,
                                    std::map<std::string, std::string>* plugin_of_env) {
  for (const std::string& path : paths) {
    std::string name;
    if (absl::Status s = LoadEnvironmentPlugin(path, registry, &name); !s.ok()) return s;
    if (plugin_of_env != nullptr) (*plugin_of_env)[name] = path;
  }
  return absl::OkStatus();
}

}  // namespace rpgpe
