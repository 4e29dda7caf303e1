#include "server/environment_catalog.h"

#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"
#include "common/text.h"

namespace rpgpe {

std::string DescribeBuild(const EnvironmentInfo& env) {
  std::string text = absl::StrCat(env.name, " version ", env.version);
  if (!env.fingerprint.empty()) absl::StrAppend(&text, " (", env.fingerprint, ")");
  return text;
}

absl::StatusOr<EnvironmentInfo> ChooseOffer(const std::vector<EnvironmentOffer>& catalog,
                                            const std::string& name, const std::string& version) {
  std::vector<const EnvironmentOffer*> named, matching;
  std::vector<std::string> names;
  for (const EnvironmentOffer& offer : catalog) {
    if (names.empty() || names.back() != offer.descriptor.name) {
      names.push_back(offer.descriptor.name);
    }
    if (offer.descriptor.name != name) continue;
    named.push_back(&offer);
    if (version.empty() || offer.descriptor.version == version) matching.push_back(&offer);
  }
  const auto builds = [](const std::vector<const EnvironmentOffer*>& offers) {
    std::vector<std::string> parts;
    for (const EnvironmentOffer* offer : offers) {
      parts.push_back(absl::StrCat(DescribeBuild(offer->descriptor), " on ",
                                   offer->worker_ids.size() == 1 ? "worker " : "workers ",
                                   absl::StrJoin(offer->worker_names, ", ")));
    }
    return absl::StrJoin(parts, "; ");
  };
  if (matching.empty()) {
    if (!named.empty()) {
      return absl::NotFoundError(
          absl::StrCat("env.version: no live worker offers ", QuoteForMessage(name), " version ",
                       QuoteForMessage(version), "; offered: ", builds(named)));
    }
    return absl::NotFoundError(absl::StrCat(
        "env.name: no live worker offers ", QuoteForMessage(name), "; offered: ",
        names.empty() ? "nothing (no worker is connected)" : absl::StrJoin(names, ", ")));
  }
  if (matching.size() > 1) {
    return absl::FailedPreconditionError(absl::StrCat(
        "env.name: the live workers run different builds of ", QuoteForMessage(name), ": ",
        builds(matching),
        ". A job runs on one build only (its history must not depend on which worker ran what): ",
        "pin env.version (--env-version) or stop the workers of the other builds"));
  }
  return matching.front()->descriptor;
}

EnvironmentLookup LocalEnvironmentLookup() {
  return
      [](const std::string& name, const std::string& version) -> absl::StatusOr<EnvironmentInfo> {
        absl::StatusOr<EnvironmentInfo> info = EnvironmentRegistry::Global().Info(name);
        if (!info.ok()) return absl::NotFoundError(info.status().message());
        if (!version.empty() && info->version != version) {
          return absl::NotFoundError(absl::StrCat("env.version: ", QuoteForMessage(name),
                                                  " is version ", QuoteForMessage(info->version),
                                                  ", not ", QuoteForMessage(version)));
        }
        return info;
      };
}

bool OfferMatches(const EnvironmentInfo& offer, const EnvironmentInfo& wanted) {
  return offer.name == wanted.name && offer.version == wanted.version &&
         (wanted.fingerprint.empty() || offer.fingerprint == wanted.fingerprint);
}

}  // namespace rpgpe
