// rpgpe: the command line of the rpgpe service. Each subcommand is
// registered by RegisterXxxCommand from its own file (client/*_command.h)
// and its run callback's return value is the exit code (client/command.h).
#include <CLI/CLI.hpp>

#include "client/command.h"
#include "client/evaluate_command.h"
#include "client/experiment_command.h"
#include "client/job_commands.h"
#include "client/local_command.h"
#include "client/remote_commands.h"
#include "client/render_command.h"

int main(int argc, char** argv) {
  CLI::App app{"rpgpe: variance-regularized policy gradients (PGPE, R-PGPE)", "rpgpe"};
  rpgpe::ConfigureApp(app);
  rpgpe::RegisterLocalCommand(app);
  rpgpe::RegisterEvaluateCommand(app);
  rpgpe::RegisterRemoteCommands(app);
  rpgpe::RegisterJobCommands(app);
  rpgpe::RegisterExperimentCommand(app);
  rpgpe::RegisterRenderCommand(app);
  return rpgpe::RunApp(app, argc, argv);
}
