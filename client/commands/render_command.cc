#include "client/commands/render_command.h"

#include <chrono>
#include <cstdlib>
#include <fstream>
#include <iostream>
#include <memory>
#include <nlohmann/json.hpp>
#include <sstream>
#include <string>
#include <vector>

#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/strings/str_split.h"
#include "client/command.h"
#include "client/coordinator_client.h"
#include "experiments/brush_painting.h"
#include "service/job.h"

namespace rpgpe {
namespace {

struct RenderFlags {
  explicit RenderFlags(CLI::App* app) : connection(app) {
    auto* job_opt = app->add_option("--job", job, "a finished brush job's id");
    auto* result_opt = app->add_option("--result", result, "a result JSON file");
    auto* theta_opt = app->add_option("--theta", theta, "the policy's 21 parameters, V1,V2,...");
    job_opt->excludes(result_opt)->excludes(theta_opt);
    result_opt->excludes(theta_opt);
    auto* shapes_opt = app->add_option("--shapes", shapes_file, "a shape file (docs/brush.md)");
    app->add_option("--set", set, "built-in shapes: train or test (default test)")
        ->excludes(shapes_opt)
        ->check(CLI::IsMember({"train", "test"}));
    app->add_option("--shape", names, "only the shapes of these names (repeatable)");
    app->add_option("--out", out, "strokes PNG")->capture_default_str();
    app->add_option("--trajectory", trajectory, "also draw the brush trajectory to this PNG");
    app->add_option("--width", paint.render.width, "canvas width in pixels")->capture_default_str();
    app->add_option("--height", paint.render.height, "canvas height in pixels")
        ->capture_default_str();
    app->add_option("--ink", ink, "ink colour RRGGBB")->capture_default_str();
    app->add_option("--paper", paper, "paper colour RRGGBB")->capture_default_str();
    app->add_option("--bristles", paint.render.bristles, "bristles of the texture")
        ->capture_default_str();
    app->add_option("--texture-seed", paint.render.texture_seed, "bristle texture seed")
        ->capture_default_str();
    app->add_option("--seed", paint.seed, "start-pose seed")->capture_default_str();
    app->add_option("--max-steps", paint.max_steps, "steps per stroke at most")
        ->capture_default_str();
    app->add_option("--layout", layout, "grid or as-is (default: as-is for --shapes, else grid)")
        ->check(CLI::IsMember({"grid", "as-is"}));
  }

  ConnectionFlags connection;  // with --job

  std::string job, result, theta, shapes_file, set = "test", out = "strokes.png";
  std::string trajectory, ink = "181614", paper = "faf6ec", layout;
  std::vector<std::string> names;
  PaintOptions paint;
};

absl::StatusOr<brush::Rgb> ParseColour(const std::string& flag, const std::string& text) {
  std::string hex = text;
  if (!hex.empty() && hex[0] == '#') hex = hex.substr(1);
  uint32_t value = 0;
  if (hex.size() != 6 || !absl::SimpleHexAtoi(hex, &value)) {
    return absl::InvalidArgumentError(
        absl::StrCat(flag, ": must be a colour RRGGBB (hex), got '", text, "'"));
  }
  return brush::Rgb{static_cast<uint8_t>(value >> 16), static_cast<uint8_t>(value >> 8),
                    static_cast<uint8_t>(value)};
}

absl::StatusOr<Eigen::VectorXd> EtaFromJson(const std::string& path) {
  std::ifstream in(path);
  if (!in) return absl::NotFoundError(absl::StrCat("--result: cannot read '", path, "'"));
  std::stringstream text;
  text << in.rdbuf();
  // The last non-empty line (a `local --output json` log) or the whole file.
  std::string last;
  std::istringstream lines(text.str());
  for (std::string line; std::getline(lines, line);) {
    if (line.find_first_not_of(" \t\r") != std::string::npos) last = line;
  }
  nlohmann::json j = nlohmann::json::parse(last, nullptr, /*allow_exceptions=*/false);
  if (j.is_discarded() || !j.is_object() || !j.contains("eta") || !j["eta"].is_array()) {
    return absl::InvalidArgumentError(
        absl::StrCat("--result: '", path, "' holds no JSON object with an \"eta\" array"));
  }
  Eigen::VectorXd eta(j["eta"].size());
  for (size_t i = 0; i < j["eta"].size(); ++i) {
    if (!j["eta"][i].is_number()) {
      return absl::InvalidArgumentError(absl::StrCat("--result: eta[", i, "] is not a number"));
    }
    eta[i] = j["eta"][i].get<double>();
  }
  return eta;
}

absl::StatusOr<Eigen::VectorXd> ParseTheta(const std::string& text) {
  std::vector<double> values;
  for (absl::string_view part : absl::StrSplit(text, ',')) {
    double v = 0;
    if (!absl::SimpleAtod(part, &v) || !std::isfinite(v)) {
      return absl::InvalidArgumentError(
          absl::StrCat("--theta: '", part, "' is not a finite number"));
    }
    values.push_back(v);
  }
  return Eigen::Map<Eigen::VectorXd>(values.data(), values.size());
}

// Succeeded brush job `id`'s eta and its environment parameters.
absl::Status FetchJob(JobService& jobs, const std::string& id, Eigen::VectorXd* eta,
                      BrushParams* params) {
  absl::StatusOr<Job> job = jobs.GetJob(id);
  if (!job.ok()) {
    return absl::Status(job.status().code(),
                        absl::StrCat("job ", id, ": ", job.status().message()));
  }
  if (job->spec.problem.env.name != "brush") {
    return absl::InvalidArgumentError(absl::StrCat(
        "--job: ", id, " is a '", job->spec.problem.env.name, "' job, not a brush job"));
  }
  if (job->state != JobState::kSucceeded || !job->result.has_value()) {
    return absl::FailedPreconditionError(
        absl::StrCat("--job: ", id, " has not succeeded (", JobStateName(job->state), ")"));
  }
  *eta = job->result->dist.eta;
  absl::StatusOr<BrushParams> p = BrushParams::FromEnvParams(job->spec.problem.env.params);
  if (!p.ok()) return p.status();
  *params = *p;
  return absl::OkStatus();
}

int RunRender(RenderFlags& flags) {
  absl::StatusOr<brush::Rgb> ink = ParseColour("--ink", flags.ink);
  if (!ink.ok()) return ReportError(ink.status(), kExitUsage);
  absl::StatusOr<brush::Rgb> paper = ParseColour("--paper", flags.paper);
  if (!paper.ok()) return ReportError(paper.status(), kExitUsage);
  flags.paint.render.ink = *ink;
  flags.paint.render.paper = *paper;
  if (absl::Status s = brush::ValidateRenderOptions(flags.paint.render); !s.ok()) {
    return ReportError(s, kExitUsage);
  }

  Eigen::VectorXd theta;
  if (!flags.job.empty()) {
    absl::StatusOr<std::unique_ptr<CoordinatorClient>> client =
        CoordinatorClient::Connect(flags.connection);
    if (!client.ok()) return ReportError(client.status(), ExitCodeFor(client.status()));
    if (absl::Status s = FetchJob(**client, flags.job, &theta, &flags.paint.params); !s.ok()) {
      return ReportError(s, ExitCodeFor(s));
    }
  } else if (!flags.result.empty()) {
    absl::StatusOr<Eigen::VectorXd> eta = EtaFromJson(flags.result);
    if (!eta.ok()) return ReportError(eta.status(), ExitCodeFor(eta.status()));
    theta = *eta;
  } else if (!flags.theta.empty()) {
    absl::StatusOr<Eigen::VectorXd> t = ParseTheta(flags.theta);
    if (!t.ok()) return ReportError(t.status(), kExitUsage);
    theta = *t;
  } else {
    return ReportError(absl::InvalidArgumentError("one of --job, --result or --theta is required"),
                       kExitUsage);
  }

  std::vector<brush::StrokeShape> shapes;
  if (!flags.shapes_file.empty()) {
    absl::StatusOr<std::vector<brush::StrokeShape>> loaded = brush::LoadShapes(flags.shapes_file);
    if (!loaded.ok()) return ReportError(loaded.status(), kExitUsage);
    shapes = *std::move(loaded);
  } else {
    shapes = flags.set == "train" ? brush::TrainingShapes() : brush::TestShapes();
  }
  if (!flags.names.empty()) {
    std::vector<brush::StrokeShape> chosen;
    for (const std::string& name : flags.names) {
      bool found = false;
      for (const brush::StrokeShape& s : shapes) {
        if (s.name() == name) chosen.push_back(s), found = true;
      }
      if (!found) {
        return ReportError(
            absl::InvalidArgumentError(absl::StrCat("--shape: no shape named '", name, "'")),
            kExitUsage);
      }
    }
    shapes = std::move(chosen);
  }
  flags.paint.grid_layout =
      flags.layout.empty() ? flags.shapes_file.empty() : flags.layout == "grid";

  absl::StatusOr<Painting> painting = PaintStrokes(theta, shapes, flags.paint);
  if (!painting.ok()) return ReportError(painting.status(), ExitCodeFor(painting.status()));
  if (absl::Status s = brush::WritePng(painting->strokes, flags.out); !s.ok()) {
    return ReportError(s, kExitFailure);
  }
  if (!flags.trajectory.empty()) {
    if (absl::Status s = brush::WritePng(painting->trajectory, flags.trajectory); !s.ok()) {
      return ReportError(s, kExitFailure);
    }
  }
  for (size_t i = 0; i < shapes.size(); ++i) {
    std::cout << absl::StrFormat("%-24s %4d footprints  return %.3f\n", shapes[i].name(),
                                 painting->footprints[i].size(), painting->rewards[i]);
  }
  std::cout << "wrote " << flags.out << (flags.trajectory.empty() ? "" : " and ")
            << flags.trajectory << std::endl;
  return kExitOk;
}

}  // namespace

void RegisterRenderCommand(CLI::App& app) {
  CLI::App* sub = app.add_subcommand("render", "Paint strokes with a learned brush policy");
  auto flags = std::make_shared<RenderFlags>(sub);
  SetRunCallback(sub, [flags]() { return RunRender(*flags); });
}

}  // namespace rpgpe
