"""Submit an experiment to a serving poms-master, watch it, and load its archive into numpy.

    python generate.py                      # once: the stubs, from ../../proto
    python example.py --master 127.0.0.1:50051 --env ENV_STRIKER2D --algo ALGO_MAPE_ISO --evals 20000

The token, if the master has one, comes from --token or POMS_TOKEN. Only the fields you set
are sent; the master fills the rest with its defaults (ask it with the Defaults RPC, as
--show-defaults does).
"""

import argparse
import os
import pathlib
import sys

import grpc
import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent / "generated"))
from poms.v1 import evaluation_pb2, experiments_pb2, experiments_pb2_grpc  # noqa: E402

TERMINAL = {
    experiments_pb2.EXPERIMENT_STATE_DONE,
    experiments_pb2.EXPERIMENT_STATE_FAILED,
    experiments_pb2.EXPERIMENT_STATE_CANCELLED,
}


def connect(master: str) -> experiments_pb2_grpc.ExperimentsStub:
    return experiments_pb2_grpc.ExperimentsStub(grpc.insecure_channel(master))


def token_metadata(token: str | None):
    """The `authorization: Bearer TOKEN` metadata every call sends when there is a token
    (in clear: fine on loopback or inside a cluster; use TLS elsewhere)."""
    return (("authorization", f"Bearer {token}"),) if token else ()


def watch(stub, experiment_id: str, metadata=()) -> experiments_pb2.Progress:
    """Prints a progress line per update (one line, rewritten on a terminal) until the end."""
    last = None
    for progress in stub.Watch(experiments_pb2.ExperimentRef(experiment_id=experiment_id), metadata=metadata):
        last = progress
        state = experiments_pb2.ExperimentState.Name(progress.state)
        line = (
            f"{experiment_id}: {state} {progress.evaluations}/{progress.budget} evals, "
            f"coverage {100 * progress.coverage:.2f}% ({progress.filled} cells)"
        )
        end = "\r" if sys.stdout.isatty() and progress.state not in TERMINAL else "\n"
        print(line, end=end, flush=True)
    return last


def archive(stub, experiment_id: str, metadata=()):
    """The archive as numpy arrays: cells (N,), descriptors (N, D), params (N, P)."""
    cells, descriptors, params = [], [], []
    param_count = descriptor_len = 0
    for page in stub.GetArchive(experiments_pb2.ExperimentRef(experiment_id=experiment_id), metadata=metadata):
        param_count, descriptor_len = page.param_count, page.descriptor_len
        cells.append(np.asarray(page.cells, dtype=np.uint64))
        descriptors.append(np.asarray(page.descriptors, dtype=np.float32).reshape(-1, descriptor_len))
        params.append(np.frombuffer(page.params, dtype="<f4").reshape(-1, param_count))
    if not cells:
        return np.zeros(0, np.uint64), np.zeros((0, 0), np.float32), np.zeros((0, 0), np.float32)
    return np.concatenate(cells), np.concatenate(descriptors), np.concatenate(params)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--master", default="127.0.0.1:50051", help="host:port of poms-master serve")
    parser.add_argument("--token", default=os.environ.get("POMS_TOKEN"))
    parser.add_argument("--env", default="ENV_STRIKER2D", help="an Env value, e.g. ENV_BIPEDAL_KICKER")
    parser.add_argument("--algo", default="ALGO_MAPE_ISO", help="an Algo value, e.g. ALGO_POMS")
    parser.add_argument("--evals", type=int, default=20000)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--initial-population", type=int)
    parser.add_argument("--iterations-per-loop", type=int)
    parser.add_argument("--show-defaults", action="store_true", help="print the master's defaults and stop")
    parser.add_argument("--save", help="write the archive to this .npz file")
    args = parser.parse_args()

    stub = connect(args.master)
    metadata = token_metadata(args.token)
    env = evaluation_pb2.Env.Value(args.env)
    algo = experiments_pb2.Algo.Value(args.algo)
    if args.show_defaults:
        print(stub.Defaults(experiments_pb2.DefaultsRequest(env=env, algo=algo), metadata=metadata))
        return 0

    spec = experiments_pb2.ExperimentSpec(env=env, algo=algo, evals=args.evals, seed=args.seed)
    if args.initial_population is not None:
        spec.initial_population = args.initial_population
    if args.iterations_per_loop is not None:
        spec.iterations_per_loop = args.iterations_per_loop
    try:
        submitted = stub.Submit(experiments_pb2.SubmitRequest(spec=spec), metadata=metadata)
    except grpc.RpcError as error:
        print(f"refused: {error.code().name}: {error.details()}", file=sys.stderr)
        return 1
    experiment_id = submitted.experiment_id
    print(f"submitted {experiment_id}")

    last = watch(stub, experiment_id, metadata)
    if last is None or last.state != experiments_pb2.EXPERIMENT_STATE_DONE:
        print(f"{experiment_id} did not finish: {last.error if last else 'no progress'}", file=sys.stderr)
        return 1

    cells, descriptors, params = archive(stub, experiment_id, metadata)
    print(
        f"archive: {len(cells)} elites, descriptors {descriptors.shape}, params {params.shape}, "
        f"first cell {int(cells[0]) if len(cells) else '-'}"
    )
    if args.save:
        np.savez(args.save, cells=cells, descriptors=descriptors, params=params)
        print(f"saved {args.save}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
