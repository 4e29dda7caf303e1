"""rpgpe.Policy: a trained policy taken out of a job, to run anywhere (docs/policy-file.md).

A policy file is what ``rpgpe export`` and ``Client.export_policy`` write: the
proto3 JSON mapping of rpgpe.v1.PolicyFile, with the job's policy written out
(features, centres, widths, bias), eta and tau, the normalizer of observation
normalization, the environment's name, version, fingerprint and action space,
and the job id, seed and iteration. ``Policy`` acts with it exactly as the
job's rollouts did, through rpgpe._core (common/exported_policy.h's
PolicyActor: normalize, features, policy, then clip to the action bounds or
take the argmax of a Discrete(n) space's outputs)::

    policy = rpgpe.Policy.load("pendulum.policy.json")
    obs, _ = env.reset(seed=0)
    action = policy(obs)                 # one state in, one action out
    actions = policy(batch_of_obs)       # (B, state_dim) in, (B, action_dim) out

``policy(obs)`` acts with eta, the mean of the search distribution: the
policy a user deploys. The job's test return measures the distribution
instead (theta ~ N(eta, tau^2) per test episode): ``test_thetas()`` and
``reset_args(e)`` give a user's own loop the job's test episodes exactly, and
``rpgpe.evaluate(policy, env, test=True)`` runs them (its return equals the
job's test return bit for bit).
"""

from __future__ import annotations

import os
from typing import Any, Callable, Mapping, Optional, Union

import numpy as np

from rpgpe import _core
from rpgpe._proto.rpgpe.v1 import rpgpe_pb2 as pb
from rpgpe.errors import FailedPreconditionError, InvalidArgumentError

__all__ = ["Policy", "evaluate", "export", "raise_core_error", "MAX_EPISODES"]

# common/job_spec.h's kMaxTestEpisodes: the most episodes one evaluation runs.
MAX_EPISODES = 1_000_000
# proto/policy_file.h's kMaxPolicyFileBytes: the largest policy file read.
MAX_FILE_BYTES = 1 << 30

# common/random.h's StreamIds of a test episode's theta and environment.
_TEST_PARAMETER_STREAM = 2
_TEST_ROLLOUT_STREAM = 3


def raise_core_error(error: Exception) -> None:
    """Re-raises an rpgpe._core error as the SDK's: ValueError as InvalidArgumentError,
    "FAILED_PRECONDITION: ..." as FailedPreconditionError."""
    import grpc
    if isinstance(error, ValueError):
        raise InvalidArgumentError(grpc.StatusCode.INVALID_ARGUMENT, str(error)) from None
    text = str(error)
    code, _, message = text.partition(": ")
    if code == "FAILED_PRECONDITION":
        raise FailedPreconditionError(grpc.StatusCode.FAILED_PRECONDITION, message) from None
    raise error


def export(job: bytes, best: bool, iteration: Optional[int],
           result: Callable[[], bytes], record: Callable[[int], bytes]) -> "Policy":
    """The export of a job (the serialized rpgpe.v1.Job) by service/policy_export.h's rules
    (rpgpe._core.export_inputs / assemble_export): ``result()`` and ``record(k)`` fetch the
    serialized JobResult and IterationRecord k, and are called only when the export needs
    them. What Client.policy and TrainingRun.policy share."""
    import grpc
    if best and iteration is not None:
        raise InvalidArgumentError(grpc.StatusCode.INVALID_ARGUMENT, "best: not with iteration")
    source = "best" if best else ("iteration" if iteration is not None else "")
    k = 0 if iteration is None else int(iteration)
    try:
        _, needs_result, record_iteration = _core.export_inputs(job, source, k)
    except (ValueError, RuntimeError) as e:
        raise_core_error(e)
    result_bytes = result() if needs_result else None
    record_bytes = record(record_iteration) if record_iteration >= 0 else None
    try:
        data = _core.assemble_export(job, source, k, result_bytes, record_bytes)
    except (ValueError, RuntimeError) as e:
        raise_core_error(e)
    return Policy(pb.PolicyFile.FromString(data))


class Policy:
    """A policy file's policy (see the module's docstring). Build it with ``Policy.load(path)``,
    ``Policy.from_json(text)`` or ``Client.policy(job_id)``."""

    def __init__(self, file: "pb.PolicyFile") -> None:
        self._file = file
        try:
            self._core = _core.ExportedPolicy(file.SerializeToString())
        except (ValueError, RuntimeError) as e:
            raise_core_error(e)

    # ---------------------------------------------------------------- files

    @classmethod
    def from_json(cls, text: str) -> "Policy":
        """From a policy file's text; InvalidArgumentError naming the field for a bad one."""
        try:
            data = _core.policy_file_from_json(text)
        except (ValueError, RuntimeError) as e:
            raise_core_error(e)
        file = pb.PolicyFile()
        file.ParseFromString(data)
        return cls(file)

    @classmethod
    def load(cls, path: Union[str, "os.PathLike[str]"]) -> "Policy":
        """Reads the policy file at ``path`` (at most MAX_FILE_BYTES, as ``rpgpe evaluate``)."""
        import grpc
        with open(path, "rb") as f:
            data = f.read(MAX_FILE_BYTES + 1)
        if len(data) > MAX_FILE_BYTES:
            raise InvalidArgumentError(grpc.StatusCode.INVALID_ARGUMENT,
                                       f"path: '{os.fspath(path)}' is larger than "
                                       f"{MAX_FILE_BYTES >> 20} MiB")
        return cls.from_json(data.decode("utf-8"))

    def to_json(self) -> str:
        """The file's text, exactly as ``rpgpe export`` writes it."""
        return _core.policy_file_json(self._file.SerializeToString())

    def save(self, path: Union[str, "os.PathLike[str]"]) -> None:
        """Writes the policy file to ``path`` (whole or not at all: a temporary file, then
        rename)."""
        temporary = f"{os.fspath(path)}.tmp"
        with open(temporary, "w", encoding="utf-8") as f:
            f.write(self.to_json())
        os.replace(temporary, path)

    @property
    def proto(self) -> "pb.PolicyFile":
        """A copy of the file as an rpgpe.v1.PolicyFile."""
        copy = pb.PolicyFile()
        copy.CopyFrom(self._file)
        return copy

    # ---------------------------------------------------------------- what it is

    @property
    def job_id(self) -> str:
        return self._file.job_id

    @property
    def source(self) -> str:
        """"final", "current", "best" or "iteration"."""
        return self._file.source

    @property
    def iteration(self) -> int:
        """The iteration whose distribution and normalizer these are."""
        return int(self._file.iteration)

    @property
    def test_return(self) -> Optional[float]:
        """The job's test of this distribution at ``iteration``, when it ran one."""
        return self._file.test_return if self._file.HasField("test_return") else None

    @property
    def test_episodes(self) -> int:
        return self._file.test_episodes

    @property
    def env_name(self) -> str:
        return self._file.environment.name

    @property
    def env_version(self) -> str:
        return self._file.environment.version

    @property
    def env_fingerprint(self) -> str:
        return self._file.environment.fingerprint

    @property
    def env_params(self) -> dict[str, float]:
        return dict(self._file.problem.env.params)

    @property
    def horizon(self) -> int:
        return self._file.problem.horizon

    @property
    def discount(self) -> float:
        return self._file.problem.discount

    @property
    def seed(self) -> int:
        return int(self._file.problem.seed)

    @property
    def spec(self) -> dict[str, Any]:
        """The policy as the job ran it (rpgpe.v1.PolicySpec's JSON mapping, every field the
        environment supplied written out)."""
        from google.protobuf import json_format
        return json_format.MessageToDict(self._file.problem.policy,
                                         preserving_proto_field_name=True)

    @property
    def eta(self) -> np.ndarray:
        return np.array(self._file.eta, dtype=np.float64)

    @property
    def tau(self) -> np.ndarray:
        return np.array(self._file.tau, dtype=np.float64)

    @property
    def obs_mean(self) -> Optional[np.ndarray]:
        """The normalizer's mean (obs_norm "running"), else None."""
        return np.array(self._file.obs_mean, dtype=np.float64) if self._file.obs_mean else None

    @property
    def obs_std(self) -> Optional[np.ndarray]:
        return np.array(self._file.obs_std, dtype=np.float64) if self._file.obs_std else None

    @property
    def num_params(self) -> int:
        return self._core.num_params

    @property
    def state_dim(self) -> int:
        return self._core.state_dim

    @property
    def action_dim(self) -> int:
        """The environment's action size (1 for a Discrete(n) space)."""
        return self._core.action_dim

    @property
    def discrete(self) -> bool:
        return self._core.discrete

    def __repr__(self) -> str:
        test = "" if self.test_return is None else f", test return {self.test_return:.6g}"
        return (f"rpgpe.Policy({self.env_name!r} {self.env_version}, job {self.job_id}, "
                f"{self.source} at iteration {self.iteration}{test}, d = {self.num_params})")

    # ---------------------------------------------------------------- acting

    def _run(self, obs: Any, theta: Optional[np.ndarray], mapped: bool) -> np.ndarray:
        states = np.asarray(obs, dtype=np.float64)
        try:
            out = self._core.act(states, None if theta is None else np.asarray(theta, np.float64),
                                 mapped)
        except (ValueError, RuntimeError) as e:
            raise_core_error(e)
        return out if states.ndim == 2 else out[0]

    def __call__(self, obs: Any, theta: Optional[np.ndarray] = None) -> Any:
        """The action for one state (a 1-D array of state_dim), or the actions of a batch
        ((B, state_dim) -> (B, action_dim)), as the job's environment received them: clipped to
        its declared bounds; for a Discrete(n) space the index of the largest output (an int,
        or a (B,) int array). ``theta`` (default eta) acts with other parameters."""
        actions = self._run(obs, theta, mapped=True)
        if self.discrete:
            return int(actions[0]) if actions.ndim == 1 else actions[:, 0].astype(np.int64)
        return actions

    def output(self, obs: Any, theta: Optional[np.ndarray] = None) -> np.ndarray:
        """The policy's raw outputs (before clipping or the argmax): what the estimator saw."""
        return self._run(obs, theta, mapped=False)

    # ---------------------------------------------------------------- the job's test episodes

    def test_thetas(self, episodes: Optional[int] = None) -> np.ndarray:
        """(episodes, d): the parameters of the job's test episodes 0 .. episodes - 1 at this
        iteration (theta = eta + tau * z, z from the test streams; default test_episodes)."""
        return _test_thetas(self, self.seed, self.test_episodes if episodes is None else episodes)

    def test_stream(self, episode: int) -> "_core.RandomStream":
        """The environment's random stream of test episode ``episode``: (seed, iteration,
        episode, kTestRollout)."""
        return _core.RandomStream(self.seed, self.iteration, episode, _TEST_ROLLOUT_STREAM)

    def reset_args(self, episode: int) -> dict[str, Any]:
        """``env.reset(**policy.reset_args(e))``: the seed and options an rpgpe rollout passes
        to a Python environment's reset for test episode ``episode`` (docs/python.md,
        "Randomness")."""
        from rpgpe._environment import _derived_seed
        stream = self.test_stream(episode)
        return {"seed": _derived_seed(stream), "options": {"rpgpe_stream": stream}}


def _test_thetas(policy: Policy, seed: int, episodes: int) -> np.ndarray:
    """(episodes, d): the thetas of test episodes 0 .. episodes - 1 at the policy's iteration
    on the streams of ``seed`` (SampleTheta, kTestParameter, iid)."""
    import grpc
    if not 0 <= episodes <= MAX_EPISODES:
        raise InvalidArgumentError(grpc.StatusCode.INVALID_ARGUMENT,
                                   f"episodes: must be in [0, {MAX_EPISODES}], got {episodes}")
    return _core.sample_thetas(policy.eta, policy.tau, seed, policy.iteration, 0, episodes, 0,
                               _TEST_PARAMETER_STREAM)


def evaluate(policy: Policy, env: Any, *, episodes: Optional[int] = None, test: bool = False,
             params: Optional[Mapping[str, float]] = None, seed: Optional[int] = None,
             horizon: Optional[int] = None, check_fingerprint: bool = True) -> float:
    """The mean return of ``episodes`` episodes of ``policy`` on ``env`` (an rpgpe.Environment,
    or anything ``rpgpe.serve`` takes, e.g. rpgpe.gymnasium_env(...)), each on the test
    streams of the policy's iteration: with ``test=False`` the deterministic policy eta (what
    ``rpgpe evaluate --policy-file`` runs; default 100 episodes); with ``test=True`` the job's
    test episodes again (theta ~ N(eta, tau^2); default test_episodes), whose mean is the job's
    test return bit for bit. ``params`` override the file's environment parameters, ``seed``
    the streams' seed and ``horizon`` the episode length (as ``rpgpe evaluate --policy-file F
    --env-param/--seed/--horizon``; the mean is then no longer the job's test).
    FailedPreconditionError when the environment's fingerprint is not the one the policy was
    trained on (``check_fingerprint=False`` runs it anyway)."""
    from rpgpe._environment import Rollout, RolloutError, as_environment
    from rpgpe._fingerprint import environment_fingerprint
    from rpgpe._policy import PolicySpec
    import grpc

    descriptor = env if hasattr(env, "to_proto") else as_environment(policy.env_name, env)
    if descriptor.name != policy.env_name:
        raise InvalidArgumentError(grpc.StatusCode.INVALID_ARGUMENT,
                                   f"env: the policy was trained on '{policy.env_name}', not "
                                   f"'{descriptor.name}'")
    if check_fingerprint and policy.env_fingerprint:
        here = environment_fingerprint(descriptor)
        if here != policy.env_fingerprint:
            raise FailedPreconditionError(
                grpc.StatusCode.FAILED_PRECONDITION,
                f"environment '{descriptor.name}': this build's fingerprint is {here}, the policy "
                f"was trained on {policy.env_fingerprint} (another build of the environment; its "
                "returns would not compare)")
    count = (policy.test_episodes if test and policy.test_episodes > 0 else 100) \
        if episodes is None else episodes
    if not 1 <= count <= MAX_EPISODES:
        raise InvalidArgumentError(grpc.StatusCode.INVALID_ARGUMENT,
                                   f"episodes: must be in [1, {MAX_EPISODES}], got {count}")
    if seed is not None and not 0 <= int(seed) < 2**64:
        raise InvalidArgumentError(grpc.StatusCode.INVALID_ARGUMENT,
                                   f"seed: must be in [0, 2^64), got {seed}")
    try:
        rollout = Rollout(descriptor, {**policy.env_params, **(params or {})},
                          PolicySpec.from_proto(policy.proto.problem.policy),
                          policy.horizon if horizon is None else horizon, policy.discount)
    except RolloutError as e:
        raise InvalidArgumentError(grpc.StatusCode.INVALID_ARGUMENT, str(e)) from None
    normalizer = (None if policy.obs_mean is None
                  else _core.ObservationNormalizer(policy.obs_mean, policy.obs_std))
    stream_seed = policy.seed if seed is None else int(seed)
    thetas = _test_thetas(policy, stream_seed, count) if test else None
    eta = policy.eta
    total = 0.0
    for e in range(count):
        theta = thetas[e] if thetas is not None else eta
        stream = _core.RandomStream(stream_seed, policy.iteration, e, _TEST_ROLLOUT_STREAM)
        try:
            ret, _, _ = rollout.run_normalized(theta, stream, normalizer=normalizer)
        except RolloutError as error:
            raise FailedPreconditionError(grpc.StatusCode.FAILED_PRECONDITION, str(error)) from None
        total += ret
    return total / count
