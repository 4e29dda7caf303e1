#include "common/environment.h"

#include <algorithm>
#include <cmath>
#include <utility>

#include "absl/status/status.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"
#include "common/names.h"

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
  for (const auto& [name, value] : params) {
    const auto param = std::find_if(info.params.begin(), info.params.end(),
                                    [&](const EnvParam& p) { return p.name == name; });
    if (param == info.params.end()) {
      std::vector<std::string> accepted;
      for (const EnvParam& p : info.params) accepted.push_back(p.name);
      return absl::InvalidArgumentError(absl::StrCat(
          "env.params: unknown parameter ", QuoteForMessage(name), " for ", info.name,
          "; accepted: ", accepted.empty() ? "none" : absl::StrJoin(accepted, ", ")));
    }
    if (!std::isfinite(value)) {
      return absl::InvalidArgumentError(
          absl::StrCat("env.params.", name, ": must be a finite number, got ", value));
    }
    const bool above_min = param->min_exclusive ? value > param->min : value >= param->min;
    const bool below_max = param->max_exclusive ? value < param->max : value <= param->max;
    if (!above_min || !below_max) {
      return absl::InvalidArgumentError(absl::StrCat(
          "env.params.", name, ": must be finite and ", DescribeRange(*param), ", got ", value));
    }
    resolved[name] = value;
  }
  return resolved;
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
