// rpgpe: the command line of the rpgpe service. Each subcommand is
// registered by RegisterXxxCommand from its own file (client/commands/)
// and its run callback's return value is the exit code (client/command.h).
#include <CLI/CLI.hpp>

#include "client/command.h"
#include "client/commands/cluster_commands.h"
#include "client/commands/evaluate_command.h"
#include "client/commands/experiment_command.h"
#include "client/commands/export_command.h"
#include "client/commands/job_commands.h"
#include "client/commands/local_command.h"
#include "client/commands/render_command.h"

int main(int argc, char** argv) {
  CLI::App app{"rpgpe: variance-regularized policy gradients (PGPE, R-PGPE)", "rpgpe"};
  rpgpe::ConfigureApp(app);
  rpgpe::RegisterLocalCommand(app);
  rpgpe::RegisterEvaluateCommand(app);
  rpgpe::RegisterJobCommands(app);
  rpgpe::RegisterExportCommand(app);
  rpgpe::RegisterClusterCommands(app);
  rpgpe::RegisterExperimentCommand(app);
  rpgpe::RegisterRenderCommand(app);
  return rpgpe::RunApp(app, argc, argv);
}
