"""bklva on a Boston Dynamics Spot with an arm (the ``spot`` extra: ``pip install 'bklva[spot]'``).

``run_spot(task, hostname, perceiver=...)`` runs the same agent, perceivers and episode
records as a simulated scene, on the robot: ``SpotConnection`` (authentication, time sync,
lease, E-Stop check, power, the safe end), ``SpotEnv`` (the environment interface: skills
behind the domain's operators, cameras as observations) and a ``Site`` read from YAML
(named places, fixed objects, cameras, time limits). See docs/spot.md.
"""

from __future__ import annotations

from bklva.envs.spot.config import (
    CERT_VAR,
    CREDENTIALS_VAR,
    PASSWORD_VAR,
    USERNAME_VAR,
    Camera,
    Credentials,
    FixedObject,
    Pose2,
    Site,
    SpotError,
    credentials,
    load_site,
)
from bklva.envs.spot.connection import SkillFailure, SpotConnection
from bklva.envs.spot.env import SpotEnv

__all__ = ["CERT_VAR", "CREDENTIALS_VAR", "PASSWORD_VAR", "USERNAME_VAR", "Camera", "Credentials", "FixedObject",
           "Pose2", "Site", "SkillFailure", "SpotConnection", "SpotEnv", "SpotError", "credentials", "load_site",
           "run_spot"]


def run_spot(task: str, hostname: str, *, perceiver, creds: Credentials | None = None, site: Site | str | None = None,
             dry_run: bool = False, allow_no_estop: bool = False, cert: str | None = None, rpc_timeout: float = 5.0,
             cleanup_seconds: float = 5.0, log=None, **episode):
    """Run the bklva agent on ``task`` on the Spot at ``hostname`` (``HOST`` or ``HOST:PORT``).

    ``perceiver`` must name objects itself (a VLM perceiver with a pointing detector): a
    robot has no simulator's masks and no ground truth. Credentials default to the
    environment (``credentials()``); ``site`` is a ``Site`` or a YAML file. ``episode``
    goes to ``bklva.evaluation.episode.run_task`` (``out_dir``, ``observer``, ``max_steps``,
    ``goal``, ``confidence``, ...). The robot is left stowed, sitting and without our lease
    however the episode ends.
    """
    from bklva.evaluation.episode import run_task

    if not getattr(perceiver, "own_names", False):
        raise SpotError("a robot has no ground truth and no simulator's masks: run it with a perceiver that finds "
                        "objects itself (--perceiver vlm with a pointing model)")
    site = site if isinstance(site, Site) else load_site(site)
    conn = SpotConnection(hostname, creds if creds is not None else credentials(), cert=cert, dry_run=dry_run,
                          allow_no_estop=allow_no_estop, limits=site.limits, rpc_timeout=rpc_timeout,
                          cleanup_seconds=cleanup_seconds, log=log)
    env = SpotEnv(task, conn, site)
    try:
        return run_task(task, perceiver=perceiver, environment=env, compute_optimal=False, **episode)
    finally:
        env.close()
