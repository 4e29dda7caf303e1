// Where the coordinator is, when a command or a worker is not told: the one
// place that reads $RPGPE_COORDINATOR.
#ifndef RPGPE_TRANSPORT_COORDINATOR_ADDRESS_H_
#define RPGPE_TRANSPORT_COORDINATOR_ADDRESS_H_

#include <string>

namespace rpgpe {

inline constexpr char kDefaultCoordinatorAddress[] = "127.0.0.1:50051";

// $RPGPE_COORDINATOR when set and not empty, else kDefaultCoordinatorAddress.
std::string DefaultCoordinatorAddress();

}  // namespace rpgpe

#endif  // RPGPE_TRANSPORT_COORDINATOR_ADDRESS_H_
