// rpgpe._core.Training: the C++ trainer (common/trainer.h) in the Python
// process, its rollouts evaluated by a Python callable (rpgpe.train runs them
// in its pool of rollout processes, python/rpgpe/_train.py).
//
// Everything crosses as serialized rpgpe.v1 messages, converted by proto/
// exactly as the coordinator converts them: the job's request (v1.JobSpec)
// and the environment's descriptor (v1.EnvironmentDescriptor, as a Python
// worker announces it) are resolved by ResolveJobSpec against that
// descriptor, and every record is IterationRecordToProto of the trainer's
// record after StripUnrecordedVectors, which is what a coordinator stores and
// streams. So a job's history through rpgpe.train is, bit for bit, its
// history through a coordinator and workers.
#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>

#include <atomic>
#include <memory>
#include <optional>
#include <string>
#include <utility>
#include <vector>

#include "absl/status/status.h"
#include "absl/strings/str_cat.h"
#include "common/environment_fingerprint.h"
#include "common/job_spec.h"
#include "common/rollout_backend.h"
#include "common/trainer.h"
#include "proto/convert.h"
#include "python/core/core_module.h"
#include "rpgpe/v1/rpgpe.pb.h"

namespace py = pybind11;

namespace rpgpe::python {
namespace {

template <typename Message>
Message Parse(const py::bytes& bytes, const char* what) {
  Message message;
  if (!message.ParseFromString(std::string(bytes))) {
    throw py::value_error(absl::StrCat(what, ": not a serialized ", Message::descriptor()->name()));
  }
  return message;
}

py::bytes Serialize(const google::protobuf::Message& message) {
  return py::bytes(message.SerializeAsString());
}

py::array_t<double> ToArray(const Eigen::VectorXd& v) {
  py::array_t<double> out(v.size());
  std::copy(v.data(), v.data() + v.size(), out.mutable_data());
  return out;
}

// Counted states (count, sum, sum of squares) as rpgpe._core.run_episode
// returns them, or None: ObservationSums (empty for None).
ObservationSums SumsFromPython(py::handle counted) {
  ObservationSums sums;
  if (counted.is_none()) return sums;
  py::tuple t = py::reinterpret_borrow<py::tuple>(counted);
  sums.count = t[0].cast<int64_t>();
  const auto vector = [](py::handle h) {
    py::array_t<double, py::array::c_style | py::array::forcecast> a =
        py::array_t<double, py::array::c_style | py::array::forcecast>::ensure(h);
    if (!a) throw py::error_already_set();
    return Eigen::VectorXd(Eigen::Map<const Eigen::VectorXd>(a.data(), a.size()));
  };
  sums.sum = vector(t[1]);
  sums.sum_squares = vector(t[2]);
  return sums;
}

// A RolloutBackend that asks Python: evaluate(kind, iteration, begin, end,
// eta, tau, sampling, normalizer) -> [(return, steps, counted), ...] in
// sample-index order, kind 0 for training samples and 1 for test episodes;
// normalizer None or the iteration's frozen (mean, std) arrays (obs_norm
// running), counted None or a training sample's states (SumsFromPython; a
// 2-tuple (return, steps) counts none). A Python exception with
// integer `code` and string `message` attributes (rpgpe's RolloutError)
// becomes that status; any other exception stops training, and Training.run
// raises it again once the trainer has returned.
class PythonBackend : public RolloutBackend {
 public:
  explicit PythonBackend(py::object evaluate) : evaluate_(std::move(evaluate)) {}

  absl::StatusOr<std::vector<RolloutResult>> Evaluate(const RolloutBatch& batch) override {
    py::gil_scoped_acquire locked;
    try {
      py::object normalizer = py::none();
      if (batch.normalizer != nullptr) {
        normalizer =
            py::make_tuple(ToArray(batch.normalizer->mean()), ToArray(batch.normalizer->std()));
      }
      py::object answer =
          evaluate_(batch.kind == SampleKind::kTest ? 1 : 0, batch.iteration, batch.begin,
                    batch.end, ToArray(batch.dist->eta), ToArray(batch.dist->tau),
                    static_cast<int>(batch.sampling), normalizer);
      std::vector<RolloutResult> results;
      results.reserve(batch.end - batch.begin);
      for (py::handle item : answer) {
        py::tuple t = py::reinterpret_borrow<py::tuple>(item);
        results.push_back(RolloutResult{t[0].cast<double>(), t[1].cast<int32_t>(),
                                        t.size() > 2 ? SumsFromPython(t[2]) : ObservationSums{}});
      }
      if (static_cast<int64_t>(results.size()) != batch.end - batch.begin) {
        return absl::InternalError(absl::StrCat("evaluate returned ", results.size(),
                                                " results for ", batch.end - batch.begin,
                                                " samples"));
      }
      return results;
    } catch (py::error_already_set& e) {
      if (py::hasattr(e.value(), "code") && py::hasattr(e.value(), "message")) {
        const int code = e.value().attr("code").cast<int>();
        const std::string message = e.value().attr("message").cast<std::string>();
        if (code > 0 && code <= 16)
          return absl::Status(static_cast<absl::StatusCode>(code), message);
      }
      error_ = std::move(e);
      return absl::CancelledError("training stopped by an exception in Python");
    }
  }

  // The Python exception that stopped training, if any.
  std::optional<py::error_already_set>& error() { return error_; }

 private:
  py::object evaluate_;
  std::optional<py::error_already_set> error_;
};

// One job resolved against one environment descriptor, ready to train.
class Training {
 public:
  Training(const py::bytes& spec_proto, const py::bytes& descriptor_proto) {
    const JobRequest request = JobRequestFromProto(Parse<v1::JobSpec>(spec_proto, "spec"));
    EnvironmentInfo env =
        EnvironmentInfoFromProto(Parse<v1::EnvironmentDescriptor>(descriptor_proto, "descriptor"));
    if (absl::Status s = ValidateEnvironmentInfo(env); !s.ok()) {
      throw py::value_error(absl::StrCat("environment descriptor: ", s.message()));
    }
    // What the coordinator records of a descriptor a worker announced.
    env.digest = DescriptorDigest(env);
    if (request.env.name != env.name) {
      throw py::value_error(absl::StrCat("env.name: the job names '", request.env.name,
                                         "' but the environment is '", env.name, "'"));
    }
    absl::StatusOr<JobSpec> spec = ResolveJobSpec(request, &env);
    if (!spec.ok()) throw py::value_error(std::string(spec.status().message()));
    spec_ = *std::move(spec);
    absl::StatusOr<int> d = ParameterDimension(spec_);
    if (!d.ok()) throw py::value_error(std::string(d.status().message()));
    num_params_ = *d;
  }

  int num_params() const { return num_params_; }
  int iterations() const { return spec_.iterations; }
  py::bytes spec() const { return Serialize(JobSpecToProto(spec_)); }
  py::bytes problem() const { return Serialize(RolloutProblemToProto(spec_.problem)); }

  // Trains to spec.iterations: on_record(bytes of a v1.IterationRecord) after
  // every iteration, then the final test episodes; returns the bytes of a
  // v1.JobResult. ValueError/RuntimeError for a job that fails (the
  // trainer's message), or the Python exception that stopped it.
  py::bytes Run(py::object evaluate, py::object on_record) {
    PythonBackend backend(std::move(evaluate));
    absl::StatusOr<std::unique_ptr<Trainer>> trainer = Trainer::Create(spec_, &backend);
    if (!trainer.ok()) throw py::value_error(std::string(trainer.status().message()));
    TrainerState state = (*trainer)->InitialState();
    std::optional<py::error_already_set> observer_error;
    absl::StatusOr<TrainingResult> result;
    {
      py::gil_scoped_release unlocked;
      result = (*trainer)->Run(&state, [&](const IterationRecord& r, const TrainerState&) {
        IterationRecord record = r;
        StripUnrecordedVectors(spec_, &record);
        const std::string bytes = IterationRecordToProto(record).SerializeAsString();
        py::gil_scoped_acquire locked;
        try {
          on_record(py::bytes(bytes));
        } catch (py::error_already_set& e) {
          observer_error = std::move(e);
          return absl::CancelledError("training stopped by an exception in Python");
        }
        return absl::OkStatus();
      });
    }
    if (observer_error) throw std::move(*observer_error);
    if (backend.error()) throw std::move(*backend.error());
    if (!result.ok()) {
      PyErr_SetObject(PyExc_RuntimeError, py::make_tuple(static_cast<int>(result.status().code()),
                                                         std::string(result.status().message()))
                                              .ptr());
      throw py::error_already_set();
    }
    return Serialize(TrainingResultToProto(*result));
  }

 private:
  JobSpec spec_;
  int num_params_ = 0;
};

}  // namespace

void DefineTrainer(py::module_& m) {
  py::class_<Training>(m, "Training",
                       "One job (a serialized v1.JobSpec request) resolved against one "
                       "environment (a serialized v1.EnvironmentDescriptor), as a coordinator "
                       "resolves it; run() trains it with the C++ trainer.")
      .def(py::init<const py::bytes&, const py::bytes&>(), py::arg("spec"), py::arg("descriptor"))
      .def_property_readonly("num_params", &Training::num_params)
      .def_property_readonly("iterations", &Training::iterations)
      .def_property_readonly("spec", &Training::spec, "The resolved v1.JobSpec, serialized.")
      .def_property_readonly("problem", &Training::problem,
                             "The resolved v1.RolloutProblem, serialized (what chunks carry).")
      .def("run", &Training::Run, py::arg("evaluate"), py::arg("on_record"));
}

}  // namespace rpgpe::python
