#include "transport/coordinator_address.h"

#include <cstdlib>

namespace rpgpe {

std::string DefaultCoordinatorAddress() {
  const char* env = std::getenv("RPGPE_COORDINATOR");
  return env != nullptr && *env != '\0' ? env : kDefaultCoordinatorAddress;
}

}  // namespace rpgpe
