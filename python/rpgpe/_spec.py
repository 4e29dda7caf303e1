"""submit()'s keyword arguments: build_spec makes the JobSpec that rpgpe.Client.submit
sends from a spec (a JobSpec or its JSON mapping) and keywords named as the CLI's flags.
Imported from rpgpe (or rpgpe.client), not from here.
"""

from __future__ import annotations

from typing import Any, Callable, Dict, Mapping, Sequence, Tuple, Union

import grpc
import numpy as np
from google.protobuf import json_format

from rpgpe._proto.rpgpe.v1 import rpgpe_pb2 as pb
from rpgpe.errors import InvalidArgumentError


def _invalid(message: str) -> InvalidArgumentError:
    return InvalidArgumentError(grpc.StatusCode.INVALID_ARGUMENT, message)

_Setter = Callable[["pb.JobSpec", Any], None]


def _set_env(spec: "pb.JobSpec", name: str) -> None:
    if name != spec.env.name:  # as --env: parameters belong to the environment they were for
        spec.env.ClearField("params")
    spec.env.name = name


def _set_env_params(spec: "pb.JobSpec", params: Mapping[str, float]) -> None:
    if not isinstance(params, Mapping):
        raise TypeError(f"must be a mapping from parameter name to number, got "
                        f"{type(params).__name__}")
    for key, value in params.items():
        spec.env.params[key] = value


def _set_max_force(spec: "pb.JobSpec", value: float) -> None:
    spec.env.params["max_force"] = value


def _set_policy(spec: "pb.JobSpec", value: Union[str, Mapping[str, Any]]) -> None:
    if isinstance(value, Mapping):  # a whole PolicySpec in the JSON mapping
        spec.ClearField("policy")
        json_format.ParseDict(dict(value), spec.policy)
        return
    spec.policy.kind = value
    if value == "linear":  # as --policy linear: drop the mlp fields
        spec.policy.ClearField("hidden")
        spec.policy.ClearField("output_tanh_scale")


def _set_repeated(message: Any, field: str, values: Sequence[Any]) -> None:
    if isinstance(values, (str, bytes)) or not hasattr(values, "__iter__"):
        raise TypeError(f"must be a sequence, got {type(values).__name__}")
    message.ClearField(field)
    getattr(message, field).extend(list(values))


def _set_rbf_centers(spec: "pb.JobSpec", centers: Sequence[Sequence[float]]) -> None:
    spec.policy.ClearField("rbf_centers")
    for row in centers:
        _set_repeated(spec.policy.rbf_centers.add(), "values", row)


def _set_eta_init(spec: "pb.JobSpec", kind: str) -> None:
    spec.eta_init = kind
    spec.ClearField("initial_eta")  # as --eta-init


def _set_initial_tau(spec: "pb.JobSpec", value: Union[float, Sequence[float]]) -> None:
    # A number sets every tau_i; a sequence sets the vector (as --initial-tau X or V1,V2,...).
    spec.ClearField("initial_tau_vector")
    spec.ClearField("initial_tau")
    if isinstance(value, (int, float, np.floating, np.integer)):
        spec.initial_tau = value
    else:
        _set_repeated(spec, "initial_tau_vector", value)


def _set_message(field: str) -> _Setter:
    """A whole sub-message (step, lambda) in the JSON mapping, or its kind as a string."""

    def setter(spec: "pb.JobSpec", value: Union[str, Mapping[str, Any]]) -> None:
        message = getattr(spec, field)
        if isinstance(value, Mapping):
            spec.ClearField(field)
            json_format.ParseDict(dict(value), getattr(spec, field))
        else:
            message.kind = value

    return setter


_INTEGER_RANGES = {
    "TYPE_INT32": (-(2**31), 2**31 - 1),
    "TYPE_INT64": (-(2**63), 2**63 - 1),
    "TYPE_UINT64": (0, 2**64 - 1),
}


def _check_integer_range(message: Any, field: str, value: Any) -> None:
    """A message naming the range when an integer does not fit its field (protobuf itself
    says only "Value out of range")."""
    if not isinstance(value, int) or isinstance(value, bool):
        return
    descriptor = message.DESCRIPTOR.fields_by_name[field]
    kind = descriptor.type
    for type_name, (low, high) in _INTEGER_RANGES.items():
        if kind == getattr(descriptor, type_name) and not low <= value <= high:
            raise ValueError(f"must be an integer in [{low}, {high}], got {value}")


MAX_ROLLOUT_BUDGET_MS = 7 * 24 * 3600 * 1000  # common/rollout.h kMaxRolloutBudgetMs (7 days)


def _set_rollout_budget_ms(spec: "pb.JobSpec", value: Any) -> None:
    """The wall time one rollout may take on a worker (ms, in [1, 7 days]): checked
    here too, as a budget outside it is never what was meant."""
    if isinstance(value, np.integer):
        value = value.item()
    if not isinstance(value, int) or isinstance(value, bool) or \
            not 1 <= value <= MAX_ROLLOUT_BUDGET_MS:
        raise ValueError(f"must be an integer in [1, {MAX_ROLLOUT_BUDGET_MS}] (ms), got "
                         f"{value!r}")
    spec.rollout_budget_ms = value


def _field(*path: str) -> _Setter:
    """Sets the scalar spec.path[0]...path[-1] (protobuf checks the type and range)."""

    def setter(spec: "pb.JobSpec", value: Any) -> None:
        message = spec
        for part in path[:-1]:
            message = getattr(message, part)
        if isinstance(value, np.generic):
            value = value.item()
        _check_integer_range(message, path[-1], value)
        setattr(message, path[-1], value)

    return setter


def _repeated(*path: str) -> _Setter:
    def setter(spec: "pb.JobSpec", values: Sequence[Any]) -> None:
        message = spec
        for part in path[:-1]:
            message = getattr(message, part)
        _set_repeated(message, path[-1], [v.item() if isinstance(v, np.generic) else v
                                          for v in values])

    return setter


# Keyword arguments of submit(): the CLI's job flags (--env-param -> env_params,
# --lambda-schedule -> lambda_schedule, ...) and the proto JobSpec's other fields.
_SUBMIT_KEYWORDS: Dict[str, _Setter] = {
    "name": _field("name"),
    "env": _set_env,
    "env_params": _set_env_params,
    "env_version": _field("env_version"),
    "env_fingerprint": _field("env_fingerprint"),
    "wait_for_env": _field("wait_for_env"),
    "max_force": _set_max_force,
    "method": _field("method"),
    "samples": _field("samples"),
    "horizon": _field("horizon"),
    "discount": _field("discount"),
    "iterations": _field("iterations"),
    "seed": _field("seed"),
    "variance_gradient": _field("variance_gradient"),
    "sampling": _field("sampling"),
    "test_episodes": _field("test_episodes"),
    "test_interval": _field("test_interval"),
    "rollout_budget_ms": _set_rollout_budget_ms,
    "record_vectors": _field("record_vectors"),
    "lambda_": _set_message("lambda"),
    "lambda_schedule": _field("lambda", "kind"),
    "lambda0": _field("lambda", "lambda0"),
    "lambda_min": _field("lambda", "min"),
    "lambda_max": _field("lambda", "max"),
    "lambda_factor": _field("lambda", "factor"),
    "step": _set_message("step"),
    "alpha": _field("step", "alpha"),
    "learning_rate": _field("step", "learning_rate"),
    "beta1": _field("step", "beta1"),
    "beta2": _field("step", "beta2"),
    "epsilon": _field("step", "epsilon"),
    "tau_floor": _field("step", "tau_floor"),
    "momentum": _field("step", "momentum"),
    "max_speed": _field("step", "max_speed"),
    "tau_learning_rate": _field("step", "tau_learning_rate"),
    "tau_max_change": _field("step", "tau_max_change"),
    "fitness_shaping": _field("fitness_shaping"),
    "preset": _field("preset"),
    "obs_norm": _field("obs_norm"),
    "eta_init": _set_eta_init,
    "initial_eta": _repeated("initial_eta"),
    "initial_tau": _set_initial_tau,
    "initial_tau_vector": _repeated("initial_tau_vector"),
    "policy": _set_policy,
    "features": _field("policy", "features"),
    "bias": _field("policy", "bias"),
    "hidden": _repeated("policy", "hidden"),
    "output_tanh_scale": _field("policy", "output_tanh_scale"),
    "rbf_width": _field("policy", "rbf_width"),
    "rbf_widths": _repeated("policy", "rbf_widths"),
    "rbf_grid": _field("policy", "rbf_grid"),
    "rbf_centers": _set_rbf_centers,
}
SUBMIT_KEYWORDS: Tuple[str, ...] = tuple(_SUBMIT_KEYWORDS)


def build_spec(spec: Union[None, Mapping[str, Any], "pb.JobSpec"] = None,
               **kwargs: Any) -> "pb.JobSpec":
    """The JobSpec submit() sends: `spec` (a JobSpec, or a dict in protobuf's JSON mapping,
    as in a --spec file), then each keyword argument applied over it, as the CLI applies
    flags over --spec. Raises TypeError for an unknown keyword, InvalidArgumentError
    (naming the keyword) for a value that does not fit its protobuf field."""
    proto = pb.JobSpec()
    if isinstance(spec, pb.JobSpec):
        proto.CopyFrom(spec)
    elif isinstance(spec, Mapping):
        try:
            json_format.ParseDict(dict(spec), proto)
        except json_format.ParseError as e:
            raise _invalid(f"spec: {e}") from None
    elif spec is not None:
        raise TypeError(f"spec must be a mapping (protobuf JSON) or a JobSpec, got "
                        f"{type(spec).__name__}")
    if "rbf_grid" in kwargs:
        # A grid of K replaces the centres and widths the spec wrote out (a bound job's
        # Job.spec, say), as --rbf-grid does; rbf_widths= may give widths again.
        proto.policy.ClearField("rbf_centers")
        proto.policy.ClearField("rbf_widths")
    for key, value in kwargs.items():
        setter = _SUBMIT_KEYWORDS.get(key)
        if setter is None:
            raise TypeError(f"submit() got an unexpected keyword argument '{key}'; accepted: "
                            + ", ".join(SUBMIT_KEYWORDS))
        try:
            setter(proto, value)
        except json_format.ParseError as e:
            raise _invalid(f"{key}: {e}") from None
        except (TypeError, ValueError) as e:
            raise _invalid(f"{key}: {e}") from None
    return proto
