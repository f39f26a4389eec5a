"""Serve a web labeler's run directory on its own: ``python -m sb3_icopro.label_server RUN_DIR``.

It shows the answers the run's label store holds and the batch left pending in ``RUN_DIR/pending`` (by a run that
was interrupted while waiting, or one that is still waiting). Answers given here are recorded in the label store
under the run's id, as the run's own page would; a waiting run picks them up, and a run resumed with
``RecordedLabeler(store, fallback=WebLabeler(...))`` replays them. ``--read-only`` takes no answers.

The server listens on 127.0.0.1 unless told otherwise; reach it from another machine through an SSH tunnel
(``ssh -L 8765:127.0.0.1:8765 <host>``) rather than listening on every interface. The token is taken from the
``SB3_ICOPRO_LABEL_TOKEN`` environment variable when set (not a command-line option, which other users can see),
else made at random. The printed URL carries a single-use code that the page exchanges for the token (a used
link is dead; the server prints a new one for the next tab). No query string is logged, at any ``--log-level``;
requests whose ``Host`` is not a loopback name (or ``--host``) are refused.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import pathlib
import sys
from collections.abc import Sequence

import uvicorn

from sb3_icopro.cli import add_version_flag
from sb3_icopro.labels.store import LabelStore, LabelStoreError
from sb3_icopro.web.access import SessionCodes
from sb3_icopro.web.app import create_app, new_token
from sb3_icopro.web.batch import PendingBatch
from sb3_icopro.web.labeler import DEFAULT_STORE, PENDING_DIR, RUN_FILE, TOKEN_ENV
from sb3_icopro.web.server import LOCALHOST, bind_socket, url_of, uvicorn_config
from sb3_icopro.web.state import LabelingState


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        prog="python -m sb3_icopro.label_server",
        description="Serve a web labeler's run directory: its stored answers and its pending batch.",
    )
    add_version_flag(parser)
    parser.add_argument("run_dir", type=pathlib.Path, help="the WebLabeler's run_dir")
    parser.add_argument("--store", type=pathlib.Path, default=None, help="label store (default: from RUN_DIR/labeler.json)")
    parser.add_argument("--run-id", default=None, help="run to show (default: from RUN_DIR/labeler.json or the pending batch)")
    parser.add_argument("--host", default=LOCALHOST, help="address to listen on (default 127.0.0.1; use an SSH tunnel)")
    parser.add_argument("--port", type=int, default=8765, help="port (default 8765; 0 for a free one)")
    parser.add_argument("--max-labels", type=int, default=None, help="label budget to show (default: from labeler.json)")
    parser.add_argument("--read-only", action="store_true", help="show the run, take no answers")
    parser.add_argument(
        "--action-names",
        type=_names,
        default=None,
        help='names of the actions, comma-separated (e.g. "push left,push right"; default: those of the pending batch)',
    )
    parser.add_argument("--log-level", default="warning", help="uvicorn log level")
    return parser.parse_args(argv)


def _names(text: str) -> list[str]:
    names = [name.strip() for name in text.split(",")]
    if not all(names):
        raise argparse.ArgumentTypeError(f"{text!r}: give one non-empty name per action, separated by commas")
    return names


def run_settings(args: argparse.Namespace) -> tuple[pathlib.Path, str, int | None]:
    """(store path, run id, max labels) from the arguments, ``labeler.json`` and the pending batch.

    :raises SystemExit: naming what is missing
    """
    info: dict = {}
    run_file = args.run_dir / RUN_FILE
    if run_file.is_file():
        try:
            info = json.loads(run_file.read_text())
        except ValueError as error:
            raise SystemExit(f"{run_file} is not readable JSON ({error})") from error
    store = args.store or (pathlib.Path(info["label_store"]) if info.get("label_store") else args.run_dir / DEFAULT_STORE)
    if not store.exists():
        raise SystemExit(f"No label store at {store}: pass --store PATH")
    run_id = args.run_id or info.get("run_id")
    if run_id is None:
        pending = args.run_dir / PENDING_DIR
        if PendingBatch.read_id(pending) is not None:
            run_id = PendingBatch.load(pending).run_id
    if run_id is None:
        with LabelStore(store) as opened:
            runs = opened.runs()
        if len(runs) != 1:
            raise SystemExit(f"{store} holds runs {runs}: pass --run-id to say which to show")
        run_id = runs[0]
    max_labels = args.max_labels if args.max_labels is not None else info.get("max_labels")
    return store, str(run_id), max_labels


def main(argv: Sequence[str] | None = None) -> None:
    args = parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    store_path, run_id, max_labels = run_settings(args)
    try:
        store = LabelStore(store_path, run_id=run_id)
    except LabelStoreError as error:
        raise SystemExit(str(error)) from error
    state = LabelingState(
        store,
        max_labels=max_labels,
        pending_dir=args.run_dir / PENDING_DIR,
        read_only=args.read_only,
        action_names=args.action_names,
    )
    token = os.environ.get(TOKEN_ENV) or new_token()
    sock = bind_socket(args.host, args.port)
    port = sock.getsockname()[1]

    def another_link() -> None:  # each link opens the page once: the next tab gets a new one
        print(f"Link used; for another tab: {url_of(args.host, port, codes.issue())}", flush=True)

    codes = SessionCodes(token, on_redeem=another_link)
    app = create_app(state, token, codes=codes, hosts=(args.host,))
    print(f"Run {run_id}, answers in {store_path}{' (read-only)' if args.read_only else ''}", flush=True)
    print(f"Label at {url_of(args.host, port, codes.issue())}", flush=True)
    if args.host not in (LOCALHOST, "localhost", "::1"):
        print(f"Warning: listening on {args.host}, not only this machine; an SSH tunnel is safer", file=sys.stderr)
    try:
        uvicorn.Server(uvicorn_config(app, args.log_level)).run(sockets=[sock])
    finally:
        sock.close()
        store.close()


if __name__ == "__main__":
    main()
