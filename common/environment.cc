#include "common/environment.h"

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

  // Every accepted parameter, the given ones over the defaults.
  EnvSpec resolved{env.name, info.default_params};
  for (const auto& [param, value] : env.params) {
    const auto known = resolved.params.find(param);
    if (known == resolved.params.end()) {
      std::vector<std::string> accepted;
      for (const auto& [name, unused] : info.default_params) accepted.push_back(name);
      return absl::InvalidArgumentError(
          absl::StrCat("env.params: unknown parameter ", QuoteForMessage(param), " for ", env.name,
                       "; accepted: ", absl::StrJoin(accepted, ", ")));
    }
    if (!std::isfinite(value)) {
      return absl::InvalidArgumentError(
          absl::StrCat("env.params.", param, ": must be a finite number, got ", value));
    }
    known->second = value;
  }
  return factory(resolved);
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
