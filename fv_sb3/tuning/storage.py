"""Where a study lives: the ``--storage`` URL checked before any work, the RDB storage, study creation.

A SQLite file by default (embedded: nothing to start; it serves the processes of ONE machine only),
any SQLAlchemy URL otherwise (PostgreSQL lets several machines share one study; on a Ray cluster whose
nodes have more than one IP address a SQLite storage is refused, :func:`cluster_storage_problem`). :func:`make_storage` gives an
:class:`optuna.storages.RDBStorage`
with a 60 s lock timeout and a heartbeat, so that a trial whose process died is marked failed.
:func:`create_study` retries the schema race of several processes creating a new database at once.
"""

from __future__ import annotations

import importlib.util
import json
import os
import time
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import optuna
import sqlalchemy.exc
from sqlalchemy.engine import make_url

__all__ = [
    "CLUSTER_STORAGE_ALLOWED", "STORAGE_ALLOWED", "STUDY_ENV", "check_study_env", "cluster_storage_problem", "StorageError",
    "create_study",
    "default_storage", "make_storage", "normalize_url", "shown_url", "storage_problem",
]

STORAGE_ALLOWED = ("sqlite:///path/study.db (a file; its folder is created) or the URL of a reachable server, "
                   "postgresql://user:pw@host:port/db or mysql://user:pw@host:port/db")
"""What ``--storage`` accepts, for the error messages."""
SCHEMES = ("sqlite", "postgresql", "mysql")
CLUSTER_STORAGE_ALLOWED = ("a PostgreSQL URL every node reaches, postgresql://user:pw@host:5432/db (a SQLite file "
                           "serves one machine only)")
"""What ``--storage`` accepts for a study run on the nodes of several machines."""

CREATE_ATTEMPTS = 20
"""Tries of :func:`create_study` when another process is creating the same database at that moment."""


class StorageError(ValueError):
    """The ``--storage`` URL is malformed, not supported, or its database cannot be reached or created."""


def default_storage(out: str | Path) -> str:
    """SQLite file ``<out>/study.db`` (embedded: nothing to start)."""
    return f"sqlite:///{Path(out).resolve() / 'study.db'}"


def shown_url(url: str) -> str:
    """``url`` as it may be printed and recorded: the password replaced by ``***``."""
    try:
        parsed = make_url(url)
    except sqlalchemy.exc.ArgumentError:
        return url
    return url if parsed.password is None else parsed.render_as_string(hide_password=True)


def normalize_url(url: str) -> str:
    """``postgresql://`` with the driver that is installed: SQLAlchemy 2.1 defaults to psycopg 3, many have psycopg2."""
    if url.startswith("postgresql://") or url.startswith("postgres://"):
        if importlib.util.find_spec("psycopg") is None and importlib.util.find_spec("psycopg2") is not None:
            return "postgresql+psycopg2://" + url.split("://", 1)[1]
    return url


def _bad(url: str, reason: str) -> str:
    return f"--storage {shown_url(url)!r} {reason}; allowed: {STORAGE_ALLOWED}"


def _sqlite_problem(url: str, database: str | None, query: Any) -> str | None:
    if not database or database == ":memory:" or query.get("mode") == "memory":
        return _bad(url, "is an in-memory database (not shared by the worker processes, lost at exit)")
    path = Path(database).expanduser()
    if path.is_dir():
        return _bad(url, f"names a folder ({path}), not a database file")
    existing = path.parent
    while not existing.exists() and existing != existing.parent:
        existing = existing.parent
    if not existing.is_dir():
        return _bad(url, f"is under {existing}, a regular file, not a folder")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        return _bad(url, f"is in a folder that cannot be created ({path.parent}: {exc.strerror or exc})")
    if not os.access(path.parent, os.W_OK | os.X_OK):
        return _bad(url, f"is in a folder this user cannot write ({path.parent})")
    if path.exists() and not os.access(path, os.R_OK | os.W_OK):
        return _bad(url, f"names a file this user cannot read and write ({path})")
    return None


def storage_problem(url: str) -> str | None:
    """What is wrong with the ``--storage`` URL before connecting (None: nothing), in one line naming
    ``--storage``, the value and what is allowed. A SQLite file's folder is created here."""
    try:
        parsed = make_url(normalize_url(url))
    except sqlalchemy.exc.ArgumentError:
        return _bad(url, "is not a URL")
    backend = parsed.get_backend_name()
    if backend not in SCHEMES:
        return _bad(url, f"has the unknown scheme {backend!r}")
    try:
        dialect = parsed.get_dialect()
    except sqlalchemy.exc.NoSuchModuleError:
        return _bad(url, f"names the unknown driver {parsed.drivername!r}")
    try:
        dialect.import_dbapi()
    except ImportError as exc:
        hint = {"postgresql": " (pip install psycopg2-binary, or fv_sb3[postgres])",
                "mysql": " (pip install mysqlclient, or pymysql with a mysql+pymysql:// URL)"}.get(backend, "")
        return _bad(url, f"needs the database driver {getattr(exc, 'name', None) or parsed.drivername}{hint}")
    if backend == "sqlite":
        return _sqlite_problem(url, parsed.database, parsed.query)
    if not parsed.host:
        return _bad(url, "names no server host")
    return None


def cluster_storage_problem(url: str, node_ips: Sequence[str]) -> str | None:
    """What is wrong with ``url`` for worker loops on nodes with the IP addresses ``node_ips`` (None: nothing).

    SQLite's file locking holds between processes of one machine only: a ``sqlite:`` storage is refused
    when the nodes have more than one address. Nodes that all share one address (a cluster on
    localhost) may share a SQLite file on its local disk.
    """
    addresses = sorted(set(node_ips))
    if url.startswith("sqlite") and len(addresses) > 1:
        shown = ", ".join(addresses[:4]) + (f" and {len(addresses) - 4} more" if len(addresses) > 4 else "")
        return (f"--storage {shown_url(url)!r} is a SQLite file, which the cluster's {len(addresses)} machines "
                f"({shown}) cannot share; allowed: {CLUSTER_STORAGE_ALLOWED}")
    return None


def make_storage(url: str) -> optuna.storages.RDBStorage:
    """An :class:`optuna.storages.RDBStorage` safe for several processes (lock timeout, heartbeat)."""
    kwargs: dict[str, Any] = {}
    url = normalize_url(url)
    if url.startswith("sqlite"):
        path = url.split(":///", 1)[-1]
        if path and path != ":memory:":
            Path(path).parent.mkdir(parents=True, exist_ok=True)
        kwargs["engine_kwargs"] = {"connect_args": {"timeout": 60}}
    elif url.startswith("postgres"):
        kwargs["engine_kwargs"] = {"pool_pre_ping": True, "connect_args": {"connect_timeout": 10}}
    else:
        kwargs["engine_kwargs"] = {"pool_pre_ping": True}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        return optuna.storages.RDBStorage(url, heartbeat_interval=30, grace_period=120, **kwargs)


def _is_creation_race(exc: Exception) -> bool:
    """A failure of creating the schema or the study because another process is doing it at that moment."""
    if isinstance(exc, sqlalchemy.exc.IntegrityError):
        return True
    text = str(exc).lower()
    return "already exists" in text or "database is locked" in text


def create_study(storage_url: str, study_name: str, directions: Sequence[str], sampler=None, pruner=None,
                 attempts: int = CREATE_ATTEMPTS) -> optuna.Study:
    """Create or load (``load_if_exists``) the study, its database schema too if the database is new.

    Two processes creating a new database at once collide on the schema (an ``IntegrityError`` or
    "table already exists"): the loser tries again, up to ``attempts`` times, and then loads what the
    winner made.

    :raise StorageError: the database cannot be reached or created (the message names ``--storage``)
    :raise ValueError: the study exists with other directions
    """
    for attempt in range(attempts):
        try:
            storage = make_storage(storage_url)
            study = optuna.create_study(storage=storage, study_name=study_name, directions=list(directions),
                                        sampler=sampler, pruner=pruner, load_if_exists=True)
            break
        except sqlalchemy.exc.SQLAlchemyError as exc:
            if attempt + 1 < attempts and _is_creation_race(exc):
                time.sleep(0.05 * (attempt + 1))
                continue
            detail = " ".join(str(getattr(exc, "orig", None) or exc).split())[:300]
            raise StorageError(_bad(storage_url, f"cannot be opened ({type(exc).__name__}: {detail})")) from None
        except ImportError as exc:
            raise StorageError(_bad(storage_url, f"needs a database driver ({exc})")) from None
    if [d.name.lower() for d in study.directions] != [d.lower() for d in directions]:
        raise ValueError(
            f"study {study_name!r} in {shown_url(storage_url)} has directions {[d.name for d in study.directions]}, "
            f"not {list(directions)}: use another --study-name or the same --objective / --multi-objective"
        )
    return study


STUDY_ENV = "env_overrides"
"""The study's user attribute holding the env options of its trials (a scenario of your own's overrides)."""


def check_study_env(study: optuna.Study, env_overrides: Mapping[str, Any]) -> None:
    """Record the env options of a new study's trials, or refuse a study made with others (a study without the
    record was made on a preset's own env).

    :raise ValueError: naming the study, both sets of options and what to do
    """
    recorded = study.user_attrs.get(STUDY_ENV)
    if recorded is None and not study.get_trials(deepcopy=False):
        study.set_user_attr(STUDY_ENV, dict(env_overrides))
        return
    recorded = dict(recorded or {})
    if json.dumps(recorded, sort_keys=True, default=str) != json.dumps(dict(env_overrides), sort_keys=True, default=str):
        raise ValueError(f"study {study.study_name!r} holds trials of the env options {recorded} (recorded), not "
                         f"{dict(env_overrides)} (asked): use another --study-name, or the same --scenario / --env-config / --set")

