// Drawing figures with gnuplot (Debian's gnuplot-nox, pngcairo terminal).
#ifndef RPGPE_EXPERIMENTS_PLOT_H_
#define RPGPE_EXPERIMENTS_PLOT_H_

#include <string>

#include "absl/status/status.h"

namespace rpgpe {

// Runs `gnuplot script` with `dir` as the working directory (the script's
// relative paths are relative to it). FailedPrecondition naming the program
// when it cannot be started (not installed), Internal with gnuplot's
// messages when the script fails.
absl::Status RunGnuplot(const std::string& gnuplot, const std::string& dir,
                        const std::string& script);

}  // namespace rpgpe

#endif  // RPGPE_EXPERIMENTS_PLOT_H_
