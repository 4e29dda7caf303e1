#include "common/environment.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <utility>

#include "absl/status/status.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"
#include "common/text.h"

namespace rpgpe {
namespace {

absl::Status UnknownName(const std::string& name, const std::vector<std::string>& names) {
  return absl::InvalidArgumentError(absl::StrCat("env.name: unknown ", QuoteForMessage(name),
                                                 "; accepted: ", absl::StrJoin(names, ", ")));
}

}  // namespace

std::map<std::string, double> EnvironmentInfo::DefaultParams() const {
  std::map<std::string, double> out;
  for (const EnvParam& p : params) out[p.name] = p.default_value;
  return out;
}

bool EnvironmentInfo::has_reward_range() const {
  return std::isfinite(reward_min) || std::isfinite(reward_max);
}

std::string DescribeRange(const EnvParam& p) {
  const bool has_min = std::isfinite(p.min);
  const bool has_max = std::isfinite(p.max);
  if (has_min && has_max) {
    return absl::StrCat("in ", p.min_exclusive ? "(" : "[", p.min, ", ", p.max,
                        p.max_exclusive ? ")" : "]");
  }
  if (has_min) return absl::StrCat(p.min_exclusive ? "> " : ">= ", p.min);
  if (has_max) return absl::StrCat(p.max_exclusive ? "< " : "<= ", p.max);
  return "any";
}

absl::StatusOr<std::map<std::string, double>> ResolveEnvParams(
    const EnvironmentInfo& info, const std::map<std::string, double>& params) {
  std::map<std::string, double> resolved = info.DefaultParams();
  for (const auto& [given_name, value] : params) {
    const std::string& name = given_name;  // a lambda cannot capture a structured binding
    const auto param = std::find_if(info.params.begin(), info.params.end(),
                                    [&name](const EnvParam& p) { return p.name == name; });
    if (param == info.params.end()) {
      std::vector<std::string> accepted;
      for (const EnvParam& p : info.params) accepted.push_back(p.name);
      return absl::InvalidArgumentError(
          absl::StrCat("env.params: unknown parameter ", QuoteForMessage(name), " for ", info.name,
                       "; accepted: ", accepted.empty() ? "none" : absl::StrJoin(accepted, ", ")));
    }
    if (!std::isfinite(value)) {
      return absl::InvalidArgumentError(
          absl::StrCat("env.params.", name, ": must be a finite number, got ", value));
    }
    const bool above_min = param->min_exclusive ? value > param->min : value >= param->min;
    const bool below_max = param->max_exclusive ? value < param->max : value <= param->max;
    if (!above_min || !below_max) {
      return absl::InvalidArgumentError(absl::StrCat("env.params.", name, ": must be finite and ",
                                                     DescribeRange(*param), ", got ", value));
    }
    resolved[name] = value;
  }
  return resolved;
}

absl::Status ValidateEnvironmentInfo(const EnvironmentInfo& info) {
  constexpr double kInf = std::numeric_limits<double>::infinity();
  constexpr size_t kMaxName = 128, kMaxText = 4096, kMaxParams = 256, kMaxCentres = 4096;
  auto bad = [&](absl::string_view field, absl::string_view what) {
    return absl::InvalidArgumentError(
        absl::StrCat("environment ", QuoteForMessage(info.name), ": ", field, ": ", what));
  };
  if (info.name.empty() || info.name.size() > kMaxName) {
    return absl::InvalidArgumentError("environment name: must be 1 to 128 bytes");
  }
  if (info.version.empty() || info.version.size() > kMaxName) {
    return bad("version", "must be 1 to 128 bytes");
  }
  if (info.description.size() > kMaxText) return bad("description", "at most 4096 bytes");
  if (info.fingerprint.size() > kMaxName) return bad("fingerprint", "at most 128 bytes");
  if (info.params.size() > kMaxParams) return bad("params", "at most 256 parameters");
  for (size_t i = 0; i < info.params.size(); ++i) {
    const EnvParam& p = info.params[i];
    if (p.name.empty() || p.name.size() > kMaxName) return bad("params", "names of 1 to 128 bytes");
    if (p.doc.size() > kMaxText) return bad(absl::StrCat("params.", p.name), "doc too long");
    for (size_t j = 0; j < i; ++j) {
      if (info.params[j].name == p.name) return bad("params", absl::StrCat("'", p.name, "' twice"));
    }
    if (std::isnan(p.min) || std::isnan(p.max) || p.min > p.max) {
      return bad(absl::StrCat("params.", p.name), "min and max must be ordered numbers");
    }
    if (!ResolveEnvParams(info, {{p.name, p.default_value}}).ok()) {
      return bad(absl::StrCat("params.", p.name), "the default is outside its own range");
    }
  }
  if (info.state_dim < 1 || info.state_dim > kMaxEnvDim) {
    return bad("state_dim", absl::StrCat("must be in [1, ", kMaxEnvDim, "]"));
  }
  if (info.action_dim < 1 || info.action_dim > kMaxEnvDim) {
    return bad("action_dim", absl::StrCat("must be in [1, ", kMaxEnvDim, "]"));
  }
  if (info.defaults.horizon < 1 || info.defaults.horizon > 1'000'000) {
    return bad("default_horizon", "must be in [1, 1000000]");
  }
  if (!(info.defaults.discount > 0.0 && info.defaults.discount <= 1.0)) {
    return bad("default_discount", "must be in (0, 1]");
  }
  if (info.defaults.features.size() > kMaxName) return bad("default_features", "too long");
  if (!info.defaults.default_rbf_centers.empty()) {
    if (info.defaults.default_rbf_centers.size() != static_cast<size_t>(info.state_dim)) {
      return bad("default_rbf_centers", "one grid per state dimension");
    }
    for (const std::vector<double>& grid : info.defaults.default_rbf_centers) {
      if (grid.empty() || grid.size() > kMaxCentres) {
        return bad("default_rbf_centers", "1 to 4096 centres per dimension");
      }
      for (double c : grid) {
        if (!std::isfinite(c)) return bad("default_rbf_centers", "must be finite");
      }
    }
  }
  // Bounds per dimension (observations, actions): empty, or `dim` ordered
  // pairs without NaN (an infinite side is no bound).
  const auto check_bounds = [&](absl::string_view field, absl::string_view unit,
                                const std::vector<double>& low, const std::vector<double>& high,
                                int dim) -> absl::Status {
    for (const std::vector<double>* bounds : {&low, &high}) {
      if (!bounds->empty() && bounds->size() != static_cast<size_t>(dim)) {
        return bad(field, absl::StrCat("empty or one per ", unit, " dimension (", dim, "), got ",
                                       bounds->size()));
      }
    }
    if (low.size() != high.size()) return bad(field, "low and high must both be given, or neither");
    for (size_t i = 0; i < low.size(); ++i) {
      if (std::isnan(low[i]) || std::isnan(high[i]) || low[i] > high[i]) {
        return bad(absl::StrCat(field, "[", i, "]"),
                   absl::StrCat("need low <= high, no NaN (an infinity is no bound), got [", low[i],
                                ", ", high[i], "]"));
      }
    }
    return absl::OkStatus();
  };
  if (absl::Status s = check_bounds("observation bounds", "state", info.observation_low,
                                    info.observation_high, info.state_dim);
      !s.ok()) {
    return s;
  }
  if (info.discrete_actions != 0) {
    if (info.discrete_actions < 2 || info.discrete_actions > kMaxDiscreteActions) {
      return bad("discrete_actions",
                 absl::StrCat("must be 0 (continuous actions) or in [2, ", kMaxDiscreteActions,
                              "], got ", info.discrete_actions));
    }
    if (info.action_dim != 1) {
      return bad("action_dim", absl::StrCat("must be 1 with discrete_actions (one index), got ",
                                            info.action_dim));
    }
    if (!info.action_low.empty() || !info.action_high.empty()) {
      return bad("action bounds", "must be empty with discrete_actions");
    }
  }
  if (absl::Status s = check_bounds("action bounds", "action", info.action_low, info.action_high,
                                    info.action_dim);
      !s.ok()) {
    return s;
  }
  // The reward range: each bound a number or an infinity of its own side
  // (-inf: no lower bound, +inf: no upper one), and ordered.
  if (std::isnan(info.reward_min) || info.reward_min == kInf) {
    return bad("reward_min",
               absl::StrCat("must be a number in [-inf, reward_max] (-inf: no lower bound), got ",
                            info.reward_min));
  }
  if (std::isnan(info.reward_max) || info.reward_max == -kInf) {
    return bad("reward_max",
               absl::StrCat("must be a number in [reward_min, +inf] (+inf: no upper bound), got ",
                            info.reward_max));
  }
  if (info.reward_min > info.reward_max) {
    return bad("reward_max", absl::StrCat("must be >= reward_min (", info.reward_min, "), got ",
                                          info.reward_max));
  }
  return absl::OkStatus();
}

// EnvironmentRegistry::Global() is defined with the built-in list in
// environments/builtin.cc.

void EnvironmentRegistry::Register(EnvironmentInfo info, EnvironmentFactory factory) {
  std::string name = info.name;
  entries_.insert_or_assign(std::move(name), std::make_pair(std::move(info), std::move(factory)));
}

absl::StatusOr<std::unique_ptr<Environment>> EnvironmentRegistry::Create(const EnvSpec& env) const {
  const auto it = entries_.find(env.name);
  if (it == entries_.end()) return UnknownName(env.name, Names());
  const auto& [info, factory] = it->second;
  absl::StatusOr<std::map<std::string, double>> params = ResolveEnvParams(info, env.params);
  if (!params.ok()) return params.status();
  return factory(EnvSpec{env.name, *std::move(params)});
}

absl::StatusOr<EnvironmentInfo> EnvironmentRegistry::Info(const std::string& name) const {
  const auto it = entries_.find(name);
  if (it == entries_.end()) return UnknownName(name, Names());
  return it->second.first;
}

std::vector<std::string> EnvironmentRegistry::Names() const {
  std::vector<std::string> names;
  names.reserve(entries_.size());
  for (const auto& [name, unused] : entries_) names.push_back(name);
  return names;
}

}  // namespace rpgpe
