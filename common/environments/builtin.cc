// The environments compiled into rpgpe. Each registers itself (its info,
// defaults and factory) from its own file; this list is the one place that
// names them all, so the registry (environment.h) depends on none of them.
#include "common/environment.h"
#include "common/environments/brush.h"
#include "common/environments/lq.h"
#include "common/environments/mountain_car.h"
#include "common/environments/synthetic.h"

namespace rpgpe {

EnvironmentRegistry& EnvironmentRegistry::Global() {
  // Built once, thread-safely (function-local static), and never destroyed so
  // it stays usable during static destruction.
  static EnvironmentRegistry* const registry = [] {
    auto* r = new EnvironmentRegistry;
    RegisterLq(r);
    RegisterMountainCar(r);
    RegisterBrush(r);
    RegisterSynthetic(r);
    return r;
  }();
  return *registry;
}

}  // namespace rpgpe
