// rpgpe._core's policy files (docs/policy-file.md): the export of a job
// assembled from its protos exactly as `rpgpe export` assembles it
// (service/policy_export.h), the file's JSON as the CLI writes and reads it
// (proto/policy_file.h), and ExportedPolicy, the policy acting as it did in
// training (common/exported_policy.h's PolicyActor).
#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>
#include <pybind11/stl.h>

#include <Eigen/Core>
#include <memory>
#include <optional>
#include <string>

#include "common/exported_policy.h"
#include "proto/convert.h"
#include "proto/policy_file.h"
#include "python/core/core_module.h"
#include "rpgpe/v1/rpgpe.pb.h"
#include "service/policy_export.h"

namespace py = pybind11;

namespace rpgpe::python {
namespace {

using DoubleArray = py::array_t<double, py::array::c_style | py::array::forcecast>;

template <typename Message>
Message Parse(const py::bytes& bytes, const char* what) {
  Message message;
  if (!message.ParseFromString(std::string(bytes))) {
    throw py::value_error(std::string(what) + ": not a serialized " +
                          Message::descriptor()->full_name());
  }
  return message;
}

// Raises the status as the SDK's errors map codes (ValueError for
// InvalidArgument, RuntimeError otherwise, with the code's name first so
// rpgpe.errors can tell them apart).
[[noreturn]] void Raise(const absl::Status& status) {
  if (status.code() == absl::StatusCode::kInvalidArgument) {
    throw py::value_error(std::string(status.message()));
  }
  throw std::runtime_error(absl::StatusCodeToString(status.code()) + ": " +
                           std::string(status.message()));
}

ExportRequest RequestOf(const std::string& source, int64_t iteration) {
  ExportRequest request;
  if (!source.empty()) {
    absl::StatusOr<ExportSource> parsed = ParseExportSource(source);
    if (!parsed.ok()) Raise(parsed.status());
    request.source = *parsed;
  }
  request.iteration = iteration;
  return request;
}

Job JobOf(const py::bytes& job_bytes) {
  absl::StatusOr<Job> job = JobFromProto(Parse<v1::Job>(job_bytes, "job"));
  if (!job.ok()) Raise(job.status());
  return *std::move(job);
}

// The exported policy, acting: a batch of observations in, actions out.
class PyExportedPolicy {
 public:
  explicit PyExportedPolicy(const py::bytes& file) {
    absl::StatusOr<ExportedPolicy> policy =
        ExportedPolicyFromProto(Parse<v1::PolicyFile>(file, "policy file"));
    if (!policy.ok()) Raise(policy.status());
    absl::StatusOr<std::unique_ptr<PolicyActor>> actor = PolicyActor::Create(*policy);
    if (!actor.ok()) Raise(actor.status());
    actor_ = *std::move(actor);
  }

  int num_params() const { return actor_->num_params(); }
  int state_dim() const { return actor_->state_dim(); }
  int policy_outputs() const { return actor_->policy_outputs(); }
  int action_dim() const { return actor_->action_dim(); }
  bool discrete() const { return actor_->discrete(); }

  // Rows of `obs` (B x state_dim, or one state) through the policy with
  // `theta` (None: eta): actions (mapped) or raw outputs, B x width.
  py::array_t<double> Run(const DoubleArray& obs, const std::optional<DoubleArray>& theta,
                          bool mapped) {
    Eigen::VectorXd parameters = actor_->eta();
    if (theta.has_value()) {
      if (theta->ndim() != 1 || theta->shape(0) != num_params()) {
        throw py::value_error("theta: must be a 1-D array of d = " + std::to_string(num_params()) +
                              " entries");
      }
      parameters = Eigen::Map<const Eigen::VectorXd>(theta->data(), num_params());
    }
    const int s = state_dim();
    int64_t rows = 0;
    if (obs.ndim() == 1 && obs.shape(0) == s) {
      rows = 1;
    } else if (obs.ndim() == 2 && obs.shape(1) == s) {
      rows = obs.shape(0);
    } else {
      throw py::value_error("obs: must be one state of " + std::to_string(s) +
                            " values or a batch of shape (B, " + std::to_string(s) + ")");
    }
    const int width = mapped ? action_dim() : policy_outputs();
    py::array_t<double> out({rows, static_cast<int64_t>(width)});
    double* data = out.mutable_data();
    Eigen::VectorXd state(s), result(width);
    for (int64_t r = 0; r < rows; ++r) {
      state = Eigen::Map<const Eigen::VectorXd>(obs.data() + r * s, s);
      if (mapped) {
        actor_->Act(parameters, state, &result);
      } else {
        actor_->Output(parameters, state, &result);
      }
      std::copy(result.data(), result.data() + width, data + r * width);
    }
    return out;
  }

 private:
  std::unique_ptr<PolicyActor> actor_;
};

}  // namespace

void DefinePolicyFile(py::module_& m) {
  m.def(
      "export_inputs",
      [](const py::bytes& job, const std::string& source, int64_t iteration) {
        absl::StatusOr<ExportInputs> inputs =
            ExportInputsFor(JobOf(job), RequestOf(source, iteration));
        if (!inputs.ok()) Raise(inputs.status());
        return py::make_tuple(ExportSourceName(inputs->source), inputs->result, inputs->record);
      },
      py::arg("job"), py::arg("source"), py::arg("iteration"),
      "(source, needs the result, the record's iteration or -1) of an export (ExportInputsFor); "
      "source '' is the default (final or current).");
  m.def(
      "assemble_export",
      [](const py::bytes& job, const std::string& source, int64_t iteration,
         std::optional<py::bytes> result, std::optional<py::bytes> record) {
        const Job parsed = JobOf(job);
        absl::StatusOr<ExportInputs> inputs = ExportInputsFor(parsed, RequestOf(source, iteration));
        if (!inputs.ok()) Raise(inputs.status());
        std::optional<TrainingResult> r;
        if (result.has_value())
          r = TrainingResultFromProto(Parse<v1::JobResult>(*result, "result"));
        std::optional<IterationRecord> k;
        if (record.has_value()) {
          k = IterationRecordFromProto(Parse<v1::IterationRecord>(*record, "record"));
        }
        absl::StatusOr<ExportedPolicy> exported =
            AssembleExport(parsed, *inputs, r ? &*r : nullptr, k ? &*k : nullptr);
        if (!exported.ok()) Raise(exported.status());
        return py::bytes(ExportedPolicyToProto(*exported).SerializeAsString());
      },
      py::arg("job"), py::arg("source"), py::arg("iteration"), py::arg("result"), py::arg("record"),
      "The serialized rpgpe.v1.PolicyFile (AssembleExport).");
  m.def(
      "policy_file_json",
      [](const py::bytes& file) {
        absl::StatusOr<ExportedPolicy> policy =
            ExportedPolicyFromProto(Parse<v1::PolicyFile>(file, "policy file"));
        if (!policy.ok()) Raise(policy.status());
        return PolicyFileJson(*policy);
      },
      py::arg("file"), "The file's JSON, as `rpgpe export` writes it.");
  m.def(
      "policy_file_from_json",
      [](const std::string& json) {
        absl::StatusOr<ExportedPolicy> policy = PolicyFileFromJson(json);
        if (!policy.ok()) Raise(policy.status());
        return py::bytes(ExportedPolicyToProto(*policy).SerializeAsString());
      },
      py::arg("json"), "The serialized rpgpe.v1.PolicyFile of a policy file's JSON, validated.");

  py::class_<PyExportedPolicy>(m, "ExportedPolicy",
                               "A policy file's policy, acting as in training "
                               "(common/exported_policy.h's PolicyActor).")
      .def(py::init<const py::bytes&>(), py::arg("file"))
      .def_property_readonly("num_params", &PyExportedPolicy::num_params)
      .def_property_readonly("state_dim", &PyExportedPolicy::state_dim)
      .def_property_readonly("policy_outputs", &PyExportedPolicy::policy_outputs)
      .def_property_readonly("action_dim", &PyExportedPolicy::action_dim)
      .def_property_readonly("discrete", &PyExportedPolicy::discrete)
      .def("act", &PyExportedPolicy::Run, py::arg("obs"), py::arg("theta") = std::nullopt,
           py::arg("mapped") = true,
           "B x width: the actions (mapped) or raw outputs of a batch of states.");
}

}  // namespace rpgpe::python
