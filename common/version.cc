#include "common/version.h"

#ifndef RPGPE_VERSION
#error "RPGPE_VERSION must be defined by the build (common/CMakeLists.txt)"
#endif

namespace rpgpe {

std::string VersionString() { return RPGPE_VERSION; }

}  // namespace rpgpe
