// The rpgpe version (CMake's project version), printed by every binary's
// --version, logged by the daemons at start and announced by workers when
// they join a coordinator.
#ifndef RPGPE_COMMON_VERSION_H_
#define RPGPE_COMMON_VERSION_H_

#include <string>

namespace rpgpe {

std::string VersionString();  // e.g. "0.1.0"

}  // namespace rpgpe

#endif  // RPGPE_COMMON_VERSION_H_
