#include "server/environment_catalog.h"

#include <algorithm>
#include <tuple>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"
#include "common/environment_fingerprint.h"
#include "common/text.h"

namespace rpgpe {
namespace {

// The rule's order of builds (environment_catalog.h): greater is preferred.
std::tuple<bool, int, int> Rank(const EnvironmentOffer& offer) {
  const int identities = static_cast<int>(offer.identities.size());
  return {identities >= 2, offer.identities_in_good_standing, identities};
}

std::string DescribeOffers(const std::vector<const EnvironmentOffer*>& offers) {
  std::vector<std::string> parts;
  for (const EnvironmentOffer* offer : offers) {
    std::string part = absl::StrCat(DescribeBuild(offer->descriptor), " on ",
                                    offer->worker_ids.size() == 1 ? "worker " : "workers ",
                                    absl::StrJoin(offer->worker_names, ", "));
    if (!offer->identities.empty()) {
      absl::StrAppend(&part, " (", offer->identities.size(),
                      offer->identities.size() == 1 ? " identity, " : " identities, ",
                      offer->identities_in_good_standing, " in good standing)");
    }
    parts.push_back(std::move(part));
  }
  return absl::StrJoin(parts, "; ");
}

}  // namespace

std::string DescribeBuild(const EnvironmentInfo& env) {
  std::string text = absl::StrCat(env.name, " version ", env.version);
  if (!env.fingerprint.empty() || !env.digest.empty()) {
    absl::StrAppend(&text, " (", env.fingerprint,
                    env.fingerprint.empty() || env.digest.empty() ? "" : ", ",
                    env.digest.empty() ? "" : "descriptor ", env.digest, ")");
  }
  return text;
}

absl::StatusOr<EnvironmentInfo> ChooseOffer(const std::vector<EnvironmentOffer>& catalog,
                                            const std::string& name, const std::string& version,
                                            const std::string& fingerprint) {
  std::vector<const EnvironmentOffer*> named, of_version, matching;
  std::vector<std::string> names;
  for (const EnvironmentOffer& offer : catalog) {
    if (names.empty() || names.back() != offer.descriptor.name) {
      names.push_back(offer.descriptor.name);
    }
    if (offer.descriptor.name != name) continue;
    named.push_back(&offer);
    if (!version.empty() && offer.descriptor.version != version) continue;
    of_version.push_back(&offer);
    if (fingerprint.empty() || offer.descriptor.fingerprint == fingerprint) {
      matching.push_back(&offer);
    }
  }
  if (matching.empty()) {
    if (!of_version.empty()) {
      return absl::NotFoundError(absl::StrCat(
          "env.fingerprint: no live worker offers ", QuoteForMessage(name), " with fingerprint ",
          QuoteForMessage(fingerprint), "; offered: ", DescribeOffers(of_version)));
    }
    if (!named.empty()) {
      return absl::NotFoundError(
          absl::StrCat("env.version: no live worker offers ", QuoteForMessage(name), " version ",
                       QuoteForMessage(version), "; offered: ", DescribeOffers(named)));
    }
    return absl::NotFoundError(absl::StrCat(
        "env.name: no live worker offers ", QuoteForMessage(name), "; offered: ",
        names.empty() ? "nothing (no worker is connected)" : absl::StrJoin(names, ", ")));
  }
  std::stable_sort(
      matching.begin(), matching.end(),
      [](const EnvironmentOffer* a, const EnvironmentOffer* b) { return Rank(*a) > Rank(*b); });
  if (matching.size() > 1 && Rank(*matching[0]) == Rank(*matching[1])) {
    return absl::FailedPreconditionError(absl::StrCat(
        "env.name: the live workers offer builds of ", QuoteForMessage(name),
        " that the coordinator's rule cannot choose between: ", DescribeOffers(matching),
        ". A job runs on one build only (its history must not depend on which worker ran what): "
        "pin one (--env-fingerprint, or --env-version), or evict the workers of the others "
        "(rpgpe workers --evict ID); docs/reliability.md section 3 states the rule"));
  }
  return matching.front()->descriptor;
}

EnvironmentLookup LocalEnvironmentLookup() {
  return [](const std::string& name, const std::string& version,
            const std::string& fingerprint) -> absl::StatusOr<EnvironmentInfo> {
    absl::StatusOr<EnvironmentInfo> info = EnvironmentRegistry::Global().Info(name);
    if (!info.ok()) return absl::NotFoundError(info.status().message());
    if (!version.empty() && info->version != version) {
      return absl::NotFoundError(absl::StrCat("env.version: ", QuoteForMessage(name),
                                              " is version ", QuoteForMessage(info->version),
                                              ", not ", QuoteForMessage(version)));
    }
    if (!fingerprint.empty()) {
      absl::StatusOr<std::string> local = EnvironmentFingerprint(name);
      if (!local.ok()) return local.status();
      if (*local != fingerprint) {
        return absl::NotFoundError(absl::StrCat("env.fingerprint: ", QuoteForMessage(name),
                                                " has fingerprint ", QuoteForMessage(*local),
                                                " here, not ", QuoteForMessage(fingerprint)));
      }
      info->fingerprint = *local;
    }
    return info;
  };
}

bool OfferMatches(const EnvironmentInfo& offer, const EnvironmentInfo& wanted) {
  return offer.name == wanted.name && offer.version == wanted.version &&
         (wanted.fingerprint.empty() || offer.fingerprint == wanted.fingerprint) &&
         (wanted.digest.empty() || offer.digest == wanted.digest);
}

}  // namespace rpgpe
