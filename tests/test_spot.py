"""bklva on a Spot, against the SDK's own servicers running in-process (tests/spot_fakes.py).

The client side is Boston Dynamics' SDK unchanged (Robot, AuthClient, LeaseClient and
LeaseKeepAlive, TimeSyncThread, EstopClient, PowerClient, ImageClient, RobotStateClient,
RobotCommandClient, ManipulationApiClient) over TLS to 127.0.0.1; the agent, the VLM
perceiver with the pointing detector, and the episode records are the ones the simulated
scenes use. Pointing goes through bklva's scripted pointing server (fed the fake robot's
frames), predicate questions through ``WorldVLM`` (answers from the fake world's truth).
"""

from __future__ import annotations

import json
import math
import os
import re
import pytest

import bklva.envs.spot.env as spot_env
from bklva.app.spot import run_spot
from bklva.envs.spot import Credentials, FixedObject, Pose2, Site, SpotConnection, SpotEnv, SpotError, credentials, load_site
from bklva.models.client import OpenAIChat
from bklva.envs.pointing_server import ScriptedPointingServer
from bklva.models.types import ModelConfig
from bklva.perception.pointing import POINTING_LABELS, PointingDetector
from bklva.perception.vlm import VLMConfig, VLMPerceiver
from spot_fakes import FakeSpot, WorldVLM

PASSWORD = "pw-7f3c9a-do-not-print"
# What the detector points at: the kinds of each task's objects (fewer requests per frame than all seven).
KINDS = {"cup-pick-place": ("cup", "receptacle", "surface"), "drawer-cleaning": ("block", "drawer", "receptacle", "surface"),
         "empty-cup-removal": ("cup", "receptacle", "surface")}
MOTION = {"walk", "stand", "sit", "stow", "carry", "arm_pose", "gaze", "gripper", "grasp", "stop"}


class Rig:
    def __init__(self, tmp_path, monkeypatch, task="cup-pick-place", **fake):
        self.task = task
        self.pointing = ScriptedPointingServer()
        self.fake = FakeSpot(tmp_path, task=task, pointing=self.pointing, password=PASSWORD, polls=1, **fake)
        self.env = None
        real_resolve = SpotEnv.resolve
        rig = self

        def resolve(env, referents):
            rig.env = env
            return real_resolve(env, referents)

        monkeypatch.setattr(spot_env.SpotEnv, "resolve", resolve)
        self.vlm = WorldVLM(self.fake, lambda: rig.env.referents if rig.env is not None else {})
        monkeypatch.setenv("BKLVA_SPOT_USERNAME", "operator")
        monkeypatch.setenv("BKLVA_SPOT_PASSWORD", PASSWORD)
        monkeypatch.setenv("BKLVA_SPOT_CERT", self.fake.cert_path)
        monkeypatch.setenv("BKLVA_CACHE", str(tmp_path / "cache"))

    def perceiver(self):
        def chat(url, model):
            return OpenAIChat(ModelConfig(model=model, base_url=url, api_key="none", timeout=120, max_retries=0),
                              use_cache=False)

        return VLMPerceiver(chat(self.vlm.base_url, "world"), config=VLMConfig(samples=1),
                            detector=PointingDetector(chat(self.pointing.base_url, "scripted-pointing"),
                                                      {t: POINTING_LABELS[t] for t in KINDS[self.task]}))

    def run(self, out=None, **kw):
        kw.setdefault("cleanup_seconds", 2.0)
        return run_spot(self.task, self.fake.hostname, perceiver=self.perceiver(), out_dir=out, **kw)

    def close(self):
        self.fake.close()
        self.pointing.close()
        self.vlm.close()


@pytest.fixture
def rig(tmp_path, monkeypatch):
    r = Rig(tmp_path, monkeypatch)
    yield r
    r.close()


def _record(out) -> list[dict]:
    return [json.loads(x) for x in (out / "episode.jsonl").read_text().splitlines()]


def _sdk_threads() -> list[str]:
    """The SDK's background threads still running (token refresh, time sync, lease check-ins)."""
    import threading
    import time

    for _ in range(50):
        left = [t.name for t in threading.enumerate()
                if any(k in t.name for k in ("token_manager", "_timesync_thread", "_periodic_check_in"))]
        if not left:
            break
        time.sleep(0.05)
    return left


def _ended_safely(fake, after: int = 0, *, stow_and_sit: bool = True) -> None:
    """After index ``after`` of the commands the robot was told to stop, then (if it can) to stow and sit;
    and the SDK's threads are gone."""
    assert _sdk_threads() == []
    tail = fake.commands[after:]
    assert "stop" in tail, fake.commands
    if stow_and_sit:
        assert tail[-2:] == ["stow", "sit"], fake.commands
        assert fake.lease_returned and fake.sitting


# -- a whole episode --------------------------------------------------------------------------

def test_cup_pick_place_end_to_end(rig, tmp_path):
    out = tmp_path / "run"
    # The site's surveyed box (its top at 0.3 m) is where the hand goes to drop the cups into it,
    # not the centre of the points the detector saw of it.
    site = Site(objects={"box1": FixedObject("box1", "receptacle", (1.0, 1.0, 0.0), (0.5, 0.4, 0.3))}, frame="vision")
    r = rig.run(out, site=site)
    assert r.success, r.reason
    drops = [a["point"] for k, a in rig.fake.sent if k == "arm_pose" and abs(a["point"][0] - 1.0) < 1e-6]
    assert len(drops) == 2 and all(abs(p[1] - 1.0) < 1e-6 and abs(p[2] - 0.5) < 1e-6 for p in drops)
    # The fake world agrees: both cups are in the box (the agent never read the world).
    assert {str(a) for a in rig.fake.state if a.pred == "inside"} == {"(inside cup1 box1)", "(inside cup2 box1)"}
    assert r.optimal is None and r.spl is None  # a robot has no known optimum
    assert "grasp" in rig.fake.commands and "walk" in rig.fake.commands
    _ended_safely(rig.fake)
    lines = _record(out)
    assert lines[0]["environment"] == f"spot:{rig.fake.hostname}"
    steps = [x for x in lines if x.get("type") == "step"]
    assert steps and all(s["legal"] for s in steps)
    assert any(s["perception"]["detections"] for s in steps)
    assert any("placeobjectinside" in s["action"] for s in steps)
    from bklva.report import build_report

    assert "spot:" in build_report(out).read_text()  # the report reads a robot's record as any other


def test_drawer_cleaning_end_to_end(tmp_path, monkeypatch):
    # Opening a drawer by its front, looking into it, taking out what it holds, closing it again.
    r = Rig(tmp_path, monkeypatch, task="drawer-cleaning")
    try:
        result = r.run(tmp_path / "run")
        assert result.success, result.reason
        state = {str(a) for a in r.fake.state}
        assert {"(inside block1 box1)", "(inside block2 box1)"} <= state and "(draweropen drawer1)" not in state
        actions = [x["action"] for x in _record(tmp_path / "run") if x.get("type") == "step"]
        for schema in ("opendrawer", "observedrawercontent", "pickobjectfromcontainer", "closedrawer"):
            assert any(schema in a for a in actions), actions
        _ended_safely(r.fake)
    finally:
        r.close()


def test_empty_cup_removal_never_picks_the_full_cup(tmp_path, monkeypatch):
    # Only the hand's top-down view tells full from empty: the robot looks into each cup, then
    # takes the empty one to the bin and leaves the full one on its table.
    r = Rig(tmp_path, monkeypatch, task="empty-cup-removal")
    try:
        result = r.run(tmp_path / "run")
        assert result.success, result.reason
        state = {str(a) for a in r.fake.state}
        assert "(inside cup2 bin1)" in state and "(on cup1 table1)" in state  # cup1 is the full one
        actions = [x["action"] for x in _record(tmp_path / "run") if x.get("type") == "step"]
        assert any("observecupcontent" in a for a in actions) and any("movetohandviewobjectfromtop" in a for a in actions)
        _ended_safely(r.fake)
    finally:
        r.close()


# -- failures: each ends the episode, with the robot told to stop and the reason in the record ---

def _failed(rig, tmp_path, pattern: str, **kw):
    out = tmp_path / "run"
    r = rig.run(out, **kw)
    assert not r.success
    assert re.search(pattern, r.reason), r.reason
    steps = [x for x in _record(out) if x.get("type") == "step"]
    assert steps[-1]["legal"] is False
    text = (out / "episode.jsonl").read_text()
    assert re.search(pattern, text)  # the reason is in the record
    return r


def test_grasp_failed(rig, tmp_path):
    rig.fake.grasp_fails = True
    _failed(rig, tmp_path, r"grasp cup\d at pixel \(\d+, \d+\) of hand_color_image: grasp failed \(MANIP_STATE_GRASP_FAILED\)")
    first = rig.fake.commands.index("grasp")
    _ended_safely(rig.fake, first)


def test_lease_taken_by_another_client(rig, tmp_path):
    rig.fake.trigger("gaze", "lease", 1)
    _failed(rig, tmp_path, r"the lease was taken by another client")
    first = rig.fake.commands.index("gaze")
    # We tried to stop it; the robot belongs to the other client now: no stow, no sit of ours.
    _ended_safely(rig.fake, first, stow_and_sit=False)
    assert not rig.fake.lease_returned and rig.fake.lease_owner == "another-client"


def test_estop_triggered_mid_skill(rig, tmp_path):
    rig.fake.trigger("walk", "estop", 2)
    _failed(rig, tmp_path, r"E-Stop triggered \(ESTOP_LEVEL_CUT\)")
    second = [i for i, c in enumerate(rig.fake.commands) if c == "walk"][1]
    _ended_safely(rig.fake, second, stow_and_sit=False)  # the motors are cut: it cannot stow or sit
    assert rig.fake.lease_returned


def test_a_command_that_times_out(rig, tmp_path):
    rig.fake.hang = {"gaze"}
    site = Site(limits={**Site().limits, "arm": 0.4})
    _failed(rig, tmp_path, r"timed out after 0.4 s \(the robot was told to stop\)", site=site)
    first = rig.fake.commands.index("gaze")
    assert rig.fake.commands[first + 1] == "stop"
    _ended_safely(rig.fake, first)


def test_the_connection_dropped(rig, tmp_path):
    rig.fake.trigger("gaze", "drop", 1)
    rig.fake.drop_seconds = 1.0
    _failed(rig, tmp_path, r"connection to the robot lost", cleanup_seconds=4.0)
    first = rig.fake.commands.index("gaze")
    # Once the connection came back, the end still stopped, stowed, sat and returned the lease.
    _ended_safely(rig.fake, first)


def test_ctrl_c_mid_episode_still_ends_safely(rig, tmp_path):
    class Interrupt:
        def start(self, *a):
            pass

        def step(self, rec, obs, belief):
            if rec.step == 2:
                raise KeyboardInterrupt

        def end(self, ep):
            pass

    with pytest.raises(KeyboardInterrupt):
        rig.run(observer=Interrupt())
    _ended_safely(rig.fake)


# -- safety and secrets --------------------------------------------------------------------------

def test_no_estop_endpoint_refuses_to_move(tmp_path, monkeypatch):
    r = Rig(tmp_path, monkeypatch, estop_endpoint=False)
    try:
        with pytest.raises(SpotError, match="no E-Stop endpoint is registered"):
            r.run()
        assert not set(r.fake.commands) & MOTION and "Lease.AcquireLease" not in r.fake.calls
        assert "Power.PowerCommand" not in r.fake.calls
        # With the explicit flag it connects, stands and looks.
        conn = SpotConnection(r.fake.hostname, credentials(), allow_no_estop=True, cleanup_seconds=1)
        with SpotEnv("cup-pick-place", conn) as env:
            obs = env.reset()
            assert {c.name for c in obs.cameras} == {"hand", "frontleft"}
        assert r.fake.commands[0] == "stand" and r.fake.lease_returned
    finally:
        r.close()


def test_an_estopped_robot_is_refused(rig):
    from bosdyn.api import estop_pb2

    rig.fake.stop_level = estop_pb2.ESTOP_LEVEL_CUT
    with pytest.raises(SpotError, match=r"the robot is E-Stopped \(ESTOP_LEVEL_CUT\): release the E-Stop first"):
        rig.run()
    assert rig.fake.commands == [] and "Lease.AcquireLease" not in rig.fake.calls


def test_dry_run_sends_no_motion(rig):
    log: list[str] = []
    r = rig.run(dry_run=True, max_steps=3, log=log.append)
    assert r.executed == 3
    assert rig.fake.commands == []  # no robot command at all, not even stand
    assert "Lease.AcquireLease" not in rig.fake.calls and "Power.PowerCommand" not in rig.fake.calls
    assert rig.fake.calls.count("Image.GetImage") >= 4  # it did look
    would = [x for x in log if x.startswith("dry run, not sent: ")]
    assert any("stand" in x for x in would) and any(x.endswith("sit") for x in would)
    assert any("walk to" in x or "gaze" in x for x in would)


def test_observations_are_the_simulated_scenes_kind(rig):
    import numpy as np

    conn = SpotConnection(rig.fake.hostname, credentials(), cleanup_seconds=1)
    with SpotEnv("cup-pick-place", conn) as env:
        obs = env.reset()
        frames = {c.name: c for c in obs.cameras}
        truth = rig.fake.frames()
        for mine, theirs in (("hand", "hand"), ("frontleft", "body")):
            f, t = frames[mine], truth[theirs]
            assert f.rgb.dtype == np.uint8 and f.rgb.shape == t.rgb.shape and np.array_equal(f.rgb, t.rgb)
            assert np.allclose(f.depth, t.depth, atol=6e-4)  # millimetres on the wire
            assert np.allclose(f.intrinsics, t.intrinsics) and np.allclose(f.pose, t.pose, atol=1e-9)
        assert obs.shows_contents and not hasattr(env, "oracle_channel")  # a robot has no simulator's truth
        assert env.resolve({}) == frozenset({spot_env.Atom("handempty", ("robot",))})


def test_the_password_is_never_written(rig, tmp_path, caplog, capsys):
    import logging

    caplog.set_level(logging.DEBUG)
    out = tmp_path / "run"
    rig.run(out, max_steps=3)
    wrong = "wrong-" + PASSWORD
    with pytest.raises(SpotError) as err:
        SpotConnection(rig.fake.hostname, Credentials("operator", wrong), cleanup_seconds=1).__enter__()
    assert "refused the login" in err.value.message
    written = [p.read_bytes() for p in out.rglob("*") if p.is_file()]
    assert written
    seen = capsys.readouterr()
    for blob in [*written, caplog.text.encode(), seen.out.encode(), seen.err.encode(), str(err.value).encode(),
                 repr(credentials()).encode(), str(credentials()).encode()]:
        assert PASSWORD.encode() not in blob


def test_credentials_from_a_file_outside_the_repository(tmp_path, monkeypatch):
    for var in ("BKLVA_SPOT_USERNAME", "BKLVA_SPOT_PASSWORD"):
        monkeypatch.delenv(var, raising=False)
    f = tmp_path / "spot.cred"
    f.write_text("operator\nfrom-file\n")
    monkeypatch.setenv("BKLVA_SPOT_CREDENTIALS", str(f))
    assert credentials() == Credentials("operator", "from-file")
    checkout = tmp_path / "checkout"
    (checkout / ".git").mkdir(parents=True)
    (checkout / "conf").mkdir()
    inside = checkout / "conf" / "spot.cred"
    inside.write_text("operator\nfrom-file\n")
    monkeypatch.setenv("BKLVA_SPOT_CREDENTIALS", str(inside))
    with pytest.raises(SpotError, match="inside the git checkout"):
        credentials()
    monkeypatch.delenv("BKLVA_SPOT_CREDENTIALS")
    with pytest.raises(SpotError, match="no robot credentials"):
        credentials()


# -- the site file -------------------------------------------------------------------------------

def test_site_file(tmp_path):
    f = tmp_path / "site.yaml"
    f.write_text("places:\n  start: [0.5, -1.0, 1.57]\n  door: {x: 2, y: 0}\nobjects:\n"
                 "  box1: {type: receptacle, position: [1.0, 1.0, 0.0], size: [0.5, 0.4, 0.3]}\n"
                 "limits: {walk: 12}\nstart: start\n")
    site = load_site(f)
    assert site.places["door"].x == 2.0 and site.start == "start" and site.limits["walk"] == 12.0
    assert site.objects["box1"].centre == (1.0, 1.0, 0.15)
    for text, why in [("objects:\n  cup9: {type: cup, position: [0,0,0], size: [1,1,1]}\n", "not a fixed type"),
                      ("place: {}\n", "unknown key"), ("limits: {walk: -1}\n", "above 0"),
                      ("places:\n  a: [1, 2]\n", "list of 3 numbers"), ("start: nowhere\n", "not one of the places"),
                      ("places: [\n", "not valid YAML"), ("frame: odom\n", "frame must be start or vision")]:
        f.write_text(text)
        with pytest.raises(SpotError, match=why):
            load_site(f)


def test_site_poses_are_read_from_the_start_of_the_run(rig):
    import math

    # The fake robot starts 1.2 m in front of its table, facing it (+y of the vision frame).
    site = Site(places={"near": Pose2(1.0, 0.0, 0.0)}, start="near",
                objects={"table1": FixedObject("table1", "surface", (1.2, 0.0, 0.0), (0.8, 0.6, 0.7))})
    conn = SpotConnection(rig.fake.hostname, credentials(), cleanup_seconds=1)
    with SpotEnv("cup-pick-place", conn, site) as env:
        env.reset()
        assert all(abs(a - b) < 1e-6 for a, b in zip(env.site_point((1.2, 0.0, 0.35)), (0.0, 1.0, 0.35)))
        assert env.top_of("table1") == pytest.approx((0.0, 1.0, 0.7))
    (goal,) = [a["goal"] for k, a in rig.fake.sent if k == "walk"]
    assert goal == pytest.approx((0.0, 0.8, math.pi / 2))


# -- the command line ----------------------------------------------------------------------------

def test_cli_runs_cup_pick_place_on_the_fake_robot(rig, tmp_path, capsys):
    from bklva.cli import main

    out, summary = tmp_path / "run", tmp_path / "summary.json"
    rc = main(["run", "cup-pick-place", "--robot", "spot", "--hostname", rig.fake.hostname,
               "--perceiver", "vlm", "--model", "world", "--base-url", rig.vlm.base_url,
               "--pointer-url", rig.pointing.base_url, "--pointer-model", "scripted-pointing", "--samples", "1",
               "--out", str(out), "--json", str(summary)])
    shown = capsys.readouterr()
    assert rc == 0, shown.out + shown.err
    assert f"cup-pick-place on spot {rig.fake.hostname}" in shown.out
    assert "success: goal known to hold" in shown.out and "optimal ?, SPL n/a" in shown.out
    doc = json.loads(summary.read_text())
    assert doc["success"] and doc["spl"] is None
    assert {str(a) for a in rig.fake.state if a.pred == "inside"} == {"(inside cup1 box1)", "(inside cup2 box1)"}
    _ended_safely(rig.fake)
    assert PASSWORD not in shown.out + shown.err
    written = [f for f in tmp_path.rglob("*") if f.is_file()]  # the record, the summary, the model cache
    assert any("cache" in str(f) for f in written)
    assert not any(PASSWORD.encode() in f.read_bytes() for f in written)


@pytest.mark.parametrize("extra, message", [
    ([], "needs the robot's address"),
    (["--hostname", "h", "--perceiver", "oracle"], "no ground truth"),
    (["--hostname", "h", "--scripted-pointing", ""], "simulator's segmentation"),
    (["--hostname", "h:notaport"], "HOST or HOST:PORT"),
    (["--hostname", "h", "--site", "/nonexistent/site.yaml"], "cannot read the site file"),
])
def test_cli_robot_options_are_checked_first(extra, message, capsys, monkeypatch, tmp_path):
    from bklva.cli import main

    monkeypatch.setenv("BKLVA_SPOT_USERNAME", "operator")
    monkeypatch.setenv("BKLVA_SPOT_PASSWORD", PASSWORD)
    args = ["run", "cup-pick-place", "--robot", "spot", *extra]
    if "--perceiver" not in extra:
        args += ["--perceiver", "vlm", "--model", "m", "--base-url", "http://127.0.0.1:9/v1",
                 "--pointer-url", "http://127.0.0.1:9/v1"]
    rc = main(args)
    err = capsys.readouterr().err
    assert rc == 2 and message in err and "Traceback" not in err and len(err.strip().splitlines()) == 1, err


def test_cli_robot_flags_need_a_robot(capsys):
    from bklva.cli import main

    assert main(["run", "cup-pick-place", "--dry-run"]) == 2
    assert "--dry-run go(es) with --robot spot" in capsys.readouterr().err


def test_cli_unreachable_robot_is_one_line(monkeypatch, capsys, tmp_path):
    from bklva.cli import main

    monkeypatch.setenv("BKLVA_SPOT_USERNAME", "operator")
    monkeypatch.setenv("BKLVA_SPOT_PASSWORD", PASSWORD)
    monkeypatch.setenv("BKLVA_CACHE", str(tmp_path / "cache"))
    rc = main(["run", "cup-pick-place", "--robot", "spot", "--hostname", "127.0.0.1:9", "--perceiver", "vlm",
               "--model", "m", "--base-url", "http://127.0.0.1:9/v1", "--pointer-url", "http://127.0.0.1:9/v1",
               "--quiet"])
    err = capsys.readouterr().err
    assert rc == 2 and "cannot reach the robot at 127.0.0.1:9" in err and PASSWORD not in err, err


def test_cli_dry_run_moves_nothing(rig, capsys, caplog):
    import logging

    from bklva.cli import main

    caplog.set_level(logging.INFO, logger="bklva.spot")
    rc = main(["run", "cup-pick-place", "--robot", "spot", "--hostname", rig.fake.hostname, "--dry-run",
               "--perceiver", "vlm", "--model", "world", "--base-url", rig.vlm.base_url,
               "--pointer-url", rig.pointing.base_url, "--pointer-model", "scripted-pointing", "--samples", "1",
               "--max-steps", "2"])
    shown = capsys.readouterr().out
    assert rc == 1 and "(dry run)" in shown and "step limit (2) reached" in shown
    assert rig.fake.commands == [] and "Lease.AcquireLease" not in rig.fake.calls
    assert "dry run, not sent: stand" in caplog.text and "dry run, not sent: sit" in caplog.text


# -- pieces ------------------------------------------------------------------------------------

def test_images_in_the_formats_a_real_spot_sends():
    import io

    import numpy as np
    from bosdyn.api import image_pb2
    from PIL import Image

    from bklva.envs.spot.observe import decode, intrinsics_matrix, pinhole_of

    I = image_pb2.Image
    rgb = (np.arange(4 * 6 * 3) % 251).astype(np.uint8).reshape(4, 6, 3)
    buf = io.BytesIO()
    Image.fromarray(rgb).save(buf, format="PNG")  # lossless, so the pixels can be compared
    png = decode(I(rows=4, cols=6, format=I.FORMAT_JPEG, data=buf.getvalue()))
    assert np.array_equal(png, rgb)
    grey = decode(I(rows=4, cols=6, format=I.FORMAT_RAW, pixel_format=I.PIXEL_FORMAT_GREYSCALE_U8,
                    data=rgb[:, :, 0].tobytes()))
    assert grey.shape == (4, 6, 3) and np.array_equal(grey[:, :, 2], rgb[:, :, 0])
    mm = np.array([[0, 1000], [1500, 65535]], dtype="<u2")
    depth = decode(I(rows=2, cols=2, format=I.FORMAT_RAW, pixel_format=I.PIXEL_FORMAT_DEPTH_U16, data=mm.tobytes()),
                   depth_scale=1000.0)
    assert depth.dtype == np.float32 and depth[0, 0] == 0.0 and depth[1, 0] == 1.5
    with pytest.raises(SpotError, match="FORMAT_RLE is not supported"):
        decode(I(rows=1, cols=1, format=I.FORMAT_RLE, data=b"\x00"))
    src = image_pb2.ImageSource(name="frontleft_fisheye_image")
    k = src.kannala_brandt.intrinsics.pinhole_intrinsics  # a fisheye model: its pinhole part
    k.focal_length.x, k.focal_length.y, k.principal_point.x, k.principal_point.y = 330.0, 331.0, 320.0, 240.0
    src.kannala_brandt.intrinsics.k1 = 0.1
    model = pinhole_of(src)
    assert isinstance(model, image_pb2.ImageSource.PinholeModel)  # what PickObjectInImage takes
    assert np.allclose(intrinsics_matrix(model), [[330, 0, 320], [0, 331, 240], [0, 0, 1]])
    assert pinhole_of(image_pb2.ImageSource(name="no model")) is None


def test_what_the_robot_knows_of_itself_is_checked_before_any_command(rig):
    conn = SpotConnection(rig.fake.hostname, credentials(), cleanup_seconds=1)
    with SpotEnv("cup-pick-place", conn) as env:
        env.reset()
        sent = len(rig.fake.commands)
        _, info = env.step("(placeobjectinside robot cup1 box1)")
        assert not info.legal and "cup1 is not an object the agent has declared" in info.reason
        env.resolve({"cup1": ("cup", (-0.13, 1.0, 0.75)), "box1": ("receptacle", (1.0, 1.0, 0.15))})
        _, info = env.step("(placeobjectinside robot cup1 box1)")
        assert not info.legal and "(holding robot cup1) is false" in info.reason
        _, info = env.step("(placeobjectinside robot box1 cup1)")
        assert not info.legal and "box1 is a receptacle, not a movable" in info.reason
        assert len(rig.fake.commands) == sent  # nothing was sent for any of them
        A = spot_env.Atom
        obs, info = env.step("(movetoreachobject robot box1)")
        assert info.legal and A("reachable", ("robot", "box1")) in obs.facts
        assert rig.fake.commands[sent:] == ["walk", "stow"]
        # The domain's effects on the robot's own predicates, a forall among them: looking into a
        # cup from above puts everything out of reach.
        obs, info = env.step("(movetohandviewobjectfromtop robot cup1)")
        assert info.legal and rig.fake.commands[-1] == "arm_pose"
        assert {A("inhandviewfromtop", ("robot", "cup1")), A("inhandview", ("robot", "cup1"))} <= obs.facts
        assert not any(a.pred == "reachable" for a in obs.facts)


def test_cli_refuses_a_robot_without_estop_in_one_line(tmp_path, monkeypatch, capsys):
    from bklva.cli import main

    r = Rig(tmp_path, monkeypatch, estop_endpoint=False)
    try:
        rc = main(["run", "cup-pick-place", "--robot", "spot", "--hostname", r.fake.hostname, "--quiet",
                   "--perceiver", "vlm", "--model", "world", "--base-url", r.vlm.base_url,
                   "--pointer-url", r.pointing.base_url, "--pointer-model", "scripted-pointing"])
        err = capsys.readouterr().err
        assert rc == 2 and err.count("\n") == 1 and "no E-Stop endpoint is registered" in err and "--allow-no-estop" in err
        assert r.fake.commands == [] and _sdk_threads() == []
    finally:
        r.close()


def test_feedback_states_read_as_done_in_progress_or_the_failure():
    from bosdyn.api import arm_command_pb2, basic_command_pb2, robot_command_pb2

    from bklva.envs.spot.connection import arm_pose_done, walk_done

    fb = robot_command_pb2.RobotCommandFeedbackResponse()
    mob = fb.feedback.synchronized_feedback.mobility_command_feedback
    mob.status = basic_command_pb2.RobotCommandFeedbackStatus.STATUS_PROCESSING
    mob.se2_trajectory_feedback.status = basic_command_pb2.SE2TrajectoryCommand.Feedback.STATUS_GOING_TO_GOAL
    assert walk_done(fb) is False
    mob.se2_trajectory_feedback.status = basic_command_pb2.SE2TrajectoryCommand.Feedback.STATUS_AT_GOAL
    assert walk_done(fb) is True
    mob.status = basic_command_pb2.RobotCommandFeedbackStatus.STATUS_COMMAND_TIMED_OUT
    assert walk_done(fb) == "the robot reports STATUS_COMMAND_TIMED_OUT"
    arm = fb.feedback.synchronized_feedback.arm_command_feedback
    arm.status = basic_command_pb2.RobotCommandFeedbackStatus.STATUS_PROCESSING
    arm.arm_cartesian_feedback.status = arm_command_pb2.ArmCartesianCommand.Feedback.STATUS_TRAJECTORY_STALLED
    assert arm_pose_done(fb) == "the robot reports STATUS_TRAJECTORY_STALLED"


ALIAS_BOMB = "a: &a [" + ",".join(['"lol"'] * 9) + "]\n" + "".join(
    f"{n}: &{n} [" + ",".join([f"*{p}"] * 9) + "]\n" for p, n in zip("abcdefgh", "bcdefghi"))


@pytest.mark.parametrize("content, why", [
    (b"places: [1, 2]\n", r"\$\.places: \[1, 2\] is not of type"),
    (b"cameras: 5\n", r"\$\.cameras: 5 is not of type"),
    (b"objects: {t: [1]}\n", r"\$\.objects\.t: \[1\] is not of type 'object'"),
    (b"limits: {walk: [1]}\n", r"\$\.limits\.walk"),
    (b"places: {p: [1.0e+400, 0, 0]}\n", "finite"),
    (bytes(range(256)), "not UTF-8 text"),
    (b"\x00\x01\x02places: {}\n", "not valid YAML"),
    (ALIAS_BOMB.encode(), "expands to more than"),
    (b"a: &a [*a]\n", "recursive alias"),
    (b"[" * 5000 + b"]" * 5000, "not valid YAML|nested too deeply"),
    (b"places: {" + b"p: [0, 0, 0], " * 1 + b"}\n" + b"#" * (2 * 1024 * 1024), "larger than"),
])
def test_bad_site_files_are_one_clear_line(tmp_path, content, why):
    f = tmp_path / "site.yaml"
    f.write_bytes(content)
    with pytest.raises(SpotError, match=why) as e:
        load_site(f)
    assert len(str(e.value).splitlines()) == 1 and len(str(e.value)) < 400


def test_alias_bomb_is_refused_fast(tmp_path):
    f = tmp_path / "site.yaml"
    f.write_text(ALIAS_BOMB)
    assert len(ALIAS_BOMB) < 500
    with pytest.raises(SpotError, match="expands to more than"):
        load_site(f)  # refused on the node graph, before anything is built (the 9**9 expansion never is)


def test_a_fifo_as_site_file_is_refused_not_read(tmp_path):
    fifo = tmp_path / "site.yaml"
    os.mkfifo(fifo)
    with pytest.raises(SpotError, match="not a regular file"):
        load_site(fifo)


def test_non_utf8_credentials_file(tmp_path, monkeypatch):
    f = tmp_path / "creds"
    f.write_bytes(b"\xff\xfeoperator\ns3cret\n")
    for var in ("BKLVA_SPOT_USERNAME", "BKLVA_SPOT_PASSWORD"):
        monkeypatch.delenv(var, raising=False)
    monkeypatch.setenv("BKLVA_SPOT_CREDENTIALS", str(f))
    with pytest.raises(SpotError, match="not UTF-8 text") as e:
        credentials()
    assert "s3cret" not in str(e.value)


def test_a_look_at_a_position_turns_the_cameras_to_it(rig):
    # A tentative object the agent declared where nothing is (a phantom): the first look turns the
    # body where it stands and gazes the hand camera at that point, the next steps back; each
    # gives views none before gave. A look at a fact afterwards puts the cameras back first.
    from bklva.observation import views_of

    conn = SpotConnection(rig.fake.hostname, credentials(), cleanup_seconds=1)
    with SpotEnv("cup-pick-place", conn) as env:
        first = env.reset()
        phantom = (0.45, 1.6, 0.9)
        env.resolve({"cup1": ("cup", (-0.13, 1.0, 0.75)), "cup9": ("cup", phantom)})
        obs, info = env.step("(movetobodyviewobject robot cup1)")
        assert info.legal
        seen = {views_of(first.cameras), views_of(obs.cameras)}
        sent = len(rig.fake.commands)
        obs, info = env.step("(lookatposition robot cup9)")
        assert info.legal and rig.fake.commands[sent:] == ["walk", "gaze"]
        gaze = [a for k, a in rig.fake.sent if k == "gaze"][-1]
        assert gaze["point"] == pytest.approx(phantom)
        assert rig.fake.view.point == pytest.approx(phantom) and rig.fake.view.target is None
        assert views_of(obs.cameras) not in seen
        seen.add(views_of(obs.cameras))
        obs, info = env.step("(lookatposition robot cup9)")
        assert info.legal and rig.fake.commands[sent + 2:] == ["walk", "stow"]
        assert views_of(obs.cameras) not in seen
        # The domain's facts are what the last move made them; the cameras go back for a look at a fact.
        assert spot_env.Atom("inview", ("robot", "cup1")) in obs.facts
        sent = len(rig.fake.commands)
        obs, info = env.step("(observenotblocked robot cup1)")
        assert info.legal and rig.fake.commands[sent:] == ["walk", "stow"]
        x, y, yaw = [a for k, a in rig.fake.sent if k == "walk"][-1]["goal"]
        assert math.dist((x, y), (-0.13, 1.0)) == pytest.approx(env.site.standoff + 0.4, abs=0.1)
        assert yaw == pytest.approx(math.atan2(1.0 - y, -0.13 - x), abs=1e-3)
        # Holding something, the hand stays as it is: the body turns alone.
        env.resolve({"cup1": ("cup", (-0.13, 1.0, 0.75)), "cup9": ("cup", phantom), "cup8": ("cup", (0.9, 1.7, 0.9))})
        env._facts = {spot_env.Atom("holding", ("robot", "cup1"))}
        sent = len(rig.fake.commands)
        _, info = env.step("(lookatposition robot cup8)")
        assert info.legal and rig.fake.commands[sent:] == ["walk"]
        _, info = env.step("(lookatposition robot cup7)")
        assert not info.legal and "cup7 is not an object the agent has declared" in info.reason
