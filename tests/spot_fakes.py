"""A Spot made of the SDK's own gRPC servicers, running in-process on 127.0.0.1 behind TLS.

``FakeSpot`` subclasses the servicers of ``bosdyn.api.*_service_pb2_grpc`` (auth,
directory, robot id, time sync, lease, E-Stop, power, image, robot state, robot command,
manipulation API) on one ``grpc.server`` with a certificate made here (``cryptography``)
for the SDK's authorities (``api.spot.robot`` and the rest); the client side is the SDK
itself, given that certificate (``create_standard_sdk(cert_resource_glob=...)``) and the port.

Behind the services is a generated task's world (``bklva.tasks``), drawn by bklva's own
renderer: the images are the scene from where the robot stands (RGB, depth aligned to it in
millimetres, the renderer's pinhole and camera pose in the snapshot), and the commands move
the world as a robot would - a walk turns the body camera to what it walked to, a gaze or
an arm pose puts the hand camera on the nearest object (a gaze at a point off every object
frames that point), a grasp at a pixel takes the body
the pixel shows, an opened gripper puts what it held on or in what is under the hand. Each
command walks through its feedback states (in progress, then done) over a few polls.

Faults, each one way a real run fails: ``grasp_fails``; ``hang`` (a command kind that never
finishes); ``trigger(kind, what, nth)`` with ``what`` = ``"estop"`` (the E-Stop cuts the
motors when the nth command of ``kind`` arrives), ``"lease"`` (another client takes the
lease), ``"drop"`` (every RPC fails for ``drop_seconds``).

``WorldVLM`` is the fake vision-language model that goes with it: an OpenAI-compatible HTTP
server answering predicate questions from the fake world's truth, reading the agent's
names through the positions the agent declared to the environment (as the simulated
environments resolve them). Everything the SDK sends is in ``FakeSpot.calls``.
"""

from __future__ import annotations

import datetime
import http.server
import json
import math
import re
import threading
import time
from concurrent import futures

import grpc
import numpy as np

from bosdyn.api import (
    auth_pb2,
    auth_service_pb2_grpc,
    directory_pb2,
    directory_service_pb2_grpc,
    estop_pb2,
    estop_service_pb2_grpc,
    geometry_pb2,
    header_pb2,
    image_pb2,
    image_service_pb2_grpc,
    lease_pb2,
    lease_service_pb2_grpc,
    manipulation_api_pb2,
    manipulation_api_service_pb2_grpc,
    power_pb2,
    power_service_pb2_grpc,
    robot_command_pb2,
    robot_command_service_pb2_grpc,
    robot_id_pb2,
    robot_id_service_pb2_grpc,
    robot_state_pb2,
    robot_state_service_pb2_grpc,
    time_sync_pb2,
    time_sync_service_pb2_grpc,
)
from bosdyn.api import basic_command_pb2 as basic
from bosdyn.api import arm_command_pb2 as arm
from bosdyn.api import gripper_command_pb2 as grip
from bosdyn.client.math_helpers import SE3Pose

from bklva.envs.names import Place, resolve
from bklva.envs.render import Renderer
from bklva.tasks.scene import Viewpoint
from bklva.pddl.model import Atom
from bklva.tasks import make_world, robot_domain
from bklva.tasks.world import ROBOT, scene_state

GRASP_PX = 8  # pixels around the asked one a grasp searches
FAR_GAZE = 0.15  # metres off every object's box at which a gaze frames the point itself
AUTHORITIES = ("api.spot.robot", "auth.spot.robot", "id.spot.robot", "payload-registration.spot.robot")
SERVICES = {  # name -> type, as a robot's directory lists them
    "robot-id": "bosdyn.api.RobotIdService", "time-sync": "bosdyn.api.TimeSyncService",
    "lease": "bosdyn.api.LeaseService", "estop": "bosdyn.api.EstopService", "power": "bosdyn.api.PowerService",
    "image": "bosdyn.api.ImageService", "robot-state": "bosdyn.api.RobotStateService",
    "robot-command": "bosdyn.api.RobotCommandService", "manipulation": "bosdyn.api.ManipulationApiService",
}
# image source -> (renderer frame, sensor frame name, depth?)
SOURCES = {
    "hand_color_image": ("hand", "hand_color_image_sensor", False),
    "hand_depth_in_hand_color_frame": ("hand", "hand_color_image_sensor", True),
    "frontleft_fisheye_image": ("body", "frontleft_fisheye", False),
    "frontleft_depth_in_visual_frame": ("body", "frontleft_fisheye", True),
}


def make_certificate(names=AUTHORITIES) -> tuple[bytes, bytes, bytes]:
    """A CA, and a server certificate it signs for ``names``: (ca_pem, key_pem, cert_pem)."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import NameOID

    now = datetime.datetime.now(datetime.timezone.utc)
    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca_name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "bklva test robot CA")])
    ca = (x509.CertificateBuilder().subject_name(ca_name).issuer_name(ca_name).public_key(ca_key.public_key())
          .serial_number(x509.random_serial_number()).not_valid_before(now - datetime.timedelta(minutes=5))
          .not_valid_after(now + datetime.timedelta(days=1))
          .add_extension(x509.BasicConstraints(ca=True, path_length=None), critical=True)
          .sign(ca_key, hashes.SHA256()))
    key = ec.generate_private_key(ec.SECP256R1())
    cert = (x509.CertificateBuilder().subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, names[0])]))
            .issuer_name(ca_name).public_key(key.public_key()).serial_number(x509.random_serial_number())
            .not_valid_before(now - datetime.timedelta(minutes=5)).not_valid_after(now + datetime.timedelta(days=1))
            .add_extension(x509.SubjectAlternativeName([x509.DNSName(n) for n in names]), critical=False)
            .sign(ca_key, hashes.SHA256()))
    pem = serialization.Encoding.PEM
    key_pem = key.private_bytes(pem, serialization.PrivateFormat.PKCS8, serialization.NoEncryption())
    return ca.public_bytes(pem), key_pem, cert.public_bytes(pem)


def _ok(response):
    response.header.error.code = header_pb2.CommonError.CODE_OK
    return response


def _pose_matrix(x, y, z, yaw) -> np.ndarray:
    m = np.eye(4)
    c, s = math.cos(yaw), math.sin(yaw)
    m[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    m[:3, 3] = (x, y, z)
    return m


class Dropped(Exception):
    pass


class FakeSpot:
    """``FakeSpot(tmp_path)``: ``.hostname`` (127.0.0.1:PORT), ``.cert_path``, ``.calls``, ``.commands``; ``close()``."""

    def __init__(self, folder, *, task: str = "cup-pick-place", seed: int = 0, username: str = "operator",
                 password: str = "secret", estop_endpoint: bool = True, polls: int = 2, pointing=None,
                 width: int = 320, height: int = 240):
        self.username, self.password = username, password
        self.world = make_world(task, seed)
        self.types = self.world.types
        self.state = set(self.world.atoms)
        self.view = self.world.start_view
        self.renderer = Renderer(width, height)
        self.pointing = pointing
        self.polls = polls
        self.lock = threading.RLock()
        self.calls: list[str] = []  # "Service.Method" of every request, in order
        self.commands: list[str] = []  # every robot / manipulation command, by kind
        self.sent: list[tuple[str, dict]] = []  # the same, with what each asked for (a goal, a point)
        self.estop_endpoint = estop_endpoint
        self.stop_level = estop_pb2.ESTOP_LEVEL_NONE
        self.powered = False
        self.sitting = True
        self.lease_epoch, self.lease_seq = "epoch-1", 0
        self.lease_owner: str | None = None
        self.lease_returned = False
        self.grasp_fails = False
        self.hang: set[str] = set()
        self.triggers: dict[str, tuple[str, int]] = {}  # kind -> (what, nth)
        self.counts: dict[str, int] = {}
        self.drop_seconds = 1.0
        self.down_until = 0.0
        self._cmds: dict[int, dict] = {}
        self._next_id = 1
        self._frames: dict[str, object] = {}  # renderer frame name -> CameraFrame, for the current scene
        self._frames_key = None
        self._served: dict[str, object] = {}  # sensor frame -> the CameraFrame last served from it
        self.hand_target = None
        self.handle: str | None = None  # the drawer whose front the gripper holds
        ca, key, cert = make_certificate()
        self.cert_path = str(folder / "robot-ca.pem")
        with open(self.cert_path, "wb") as f:
            f.write(ca)
        self.server = grpc.server(futures.ThreadPoolExecutor(max_workers=16))
        for add, servicer in self._servicers():
            add(servicer, self.server)
        self.port = self.server.add_secure_port("127.0.0.1:0", grpc.ssl_server_credentials([(key, cert)]))
        self.server.start()
        self.hostname = f"127.0.0.1:{self.port}"

    def close(self) -> None:
        self.server.stop(0)
        self.renderer.close()

    def trigger(self, kind: str, what: str, nth: int = 1) -> None:
        self.triggers[kind] = (what, nth)

    # -- the world -------------------------------------------------------------------------

    def held(self) -> str | None:
        return next((a.args[1] for a in self.state if a.pred == "holding"), None)

    def scene(self):
        return scene_state(self.world, frozenset(self.state), self.view)

    def places(self) -> dict[str, Place]:
        out = {}
        for b in self.scene().bodies:
            x, y, z = b.position
            sx, sy, sz = b.size
            if b.kind == "drawer" and b.open:
                y -= sy  # pulled out towards the robot
            out[b.name] = Place(b.name, self.types[b.name], (x, y, z + sz / 2), (sx / 2, sy / 2, sz / 2))
        return out

    def body_pose(self) -> np.ndarray:
        scene = self.scene()
        rx, ry = scene.robot_position
        frames = self.frames()
        f = frames["body"].pose[:3, 2]
        return _pose_matrix(rx, ry, 0.5, math.atan2(f[1], f[0]))

    def frames(self) -> dict:
        key = (frozenset(self.state), self.view)
        if key != self._frames_key:
            cams = self.renderer.render(self.scene(), self.view)
            self._frames = {c.name: c for c in cams}
            self._frames_key = key
            if self.pointing is not None:
                for c in cams:
                    self.pointing.register(c, self.types)
        return self._frames

    def nearest(self, point, kinds=None, xy=False) -> str | None:
        best = None
        for name, pl in self.places().items():
            if name == self.held() or (kinds and not any(robot_domain().is_subtype(self.types[name], k) for k in kinds)):
                continue
            p = np.array(point, float)
            c = np.array(pl.centre)
            # Within 5 cm of several boxes (a drawer's front in its cabinet, a cup on its table): the smallest.
            gap = pl.gap(tuple(p))
            key = ((gap > 0.05, float(np.prod(pl.half)) if gap <= 0.05 else gap) if not xy
                   else (math.dist(c[:2], p[:2]), 0.0))
            if best is None or key < best[0]:
                best = (key, name)
        return None if best is None else best[1]

    def snapshot(self, sensor: str | None = None, cam_pose=None) -> geometry_pb2.FrameTreeSnapshot:
        vision_body = self.body_pose()
        body_vision = np.linalg.inv(vision_body)
        snap = geometry_pb2.FrameTreeSnapshot()
        snap.child_to_parent_edge_map["body"].parent_frame_name = ""
        for name in ("vision", "odom"):
            snap.child_to_parent_edge_map[name].parent_frame_name = "body"
            snap.child_to_parent_edge_map[name].parent_tform_child.CopyFrom(SE3Pose.from_matrix(body_vision).to_proto())
        if sensor is not None:
            snap.child_to_parent_edge_map[sensor].parent_frame_name = "body"
            snap.child_to_parent_edge_map[sensor].parent_tform_child.CopyFrom(
                SE3Pose.from_matrix(body_vision @ cam_pose).to_proto())
        return snap

    # -- faults ----------------------------------------------------------------------------

    def _check_down(self, context) -> None:
        if time.monotonic() < self.down_until:
            context.abort(grpc.StatusCode.UNAVAILABLE, "connection dropped")

    def _fault(self, kind: str, context) -> str | None:
        n = self.counts[kind] = self.counts.get(kind, 0) + 1
        what, nth = self.triggers.get(kind, (None, 0))
        if what is None or n != nth:
            return None
        if what == "estop":
            self.stop_level = estop_pb2.ESTOP_LEVEL_CUT
            self.powered = False
        elif what == "lease":
            self.lease_seq += 1  # another client took it: ours is older now
            self.lease_owner = "another-client"
        elif what == "drop":
            self.down_until = time.monotonic() + self.drop_seconds
        return what

    def _lease_ok(self, lease) -> bool:
        return bool(lease.sequence) and lease.epoch == self.lease_epoch and lease.sequence[0] == self.lease_seq \
            and self.lease_owner == "bklva"

    # -- commands --------------------------------------------------------------------------

    def command_kind(self, cmd: robot_command_pb2.RobotCommand) -> tuple[str, dict]:
        if cmd.HasField("full_body_command"):
            return ("stop" if cmd.full_body_command.HasField("stop_request") else "full-body"), {}
        s = cmd.synchronized_command
        if s.HasField("mobility_command"):
            m = s.mobility_command
            if m.HasField("se2_trajectory_request"):
                p = m.se2_trajectory_request.trajectory.points[-1].pose
                return "walk", {"goal": (p.position.x, p.position.y, p.angle)}
            if m.HasField("stand_request"):
                return "stand", {}
            if m.HasField("sit_request"):
                return "sit", {}
        if s.HasField("arm_command"):
            a = s.arm_command
            if a.HasField("named_arm_position_command"):
                return ("stow" if a.named_arm_position_command.position == arm.NamedArmPositionsCommand.POSITIONS_STOW
                        else "carry"), {}
            if a.HasField("arm_cartesian_command"):
                p = a.arm_cartesian_command.pose_trajectory_in_task.points[-1].pose.position
                return "arm_pose", {"point": (p.x, p.y, p.z)}
            if a.HasField("arm_gaze_command"):
                p = a.arm_gaze_command.target_trajectory_in_frame1.points[-1].point
                return "gaze", {"point": (p.x, p.y, p.z)}
        if s.HasField("gripper_command"):
            g = s.gripper_command.claw_gripper_command.trajectory.points[-1].point
            return "gripper", {"open": g}
        return "other", {}

    def finish(self, kind: str, args: dict) -> None:
        """What a finished command does to the world."""
        if kind == "walk":
            x, y, yaw = args["goal"]
            ahead = (x + 0.9 * math.cos(yaw), y + 0.9 * math.sin(yaw), 0.7)
            target = self.nearest(ahead, xy=True)
            self.view = Viewpoint("body", target)
        elif kind == "gaze":
            # At an object, the hand camera frames it; at a point off every object (where a
            # detector pointed at nothing), it frames that point.
            near = self.nearest(args["point"])
            off = near is None or self.places()[near].gap(tuple(args["point"])) > FAR_GAZE
            self.view = Viewpoint("hand", None, tuple(args["point"])) if off else Viewpoint("hand", near)
        elif kind == "arm_pose" and self.handle is not None:
            # Pulling the held drawer front towards the body opens it; pushing it away closes it.
            d = self.handle
            body = self.body_pose()[:2, 3]
            front = np.array(self.places()[d].centre[:2])
            pull = math.dist(body, args["point"][:2]) < math.dist(body, front)
            inside = [a.args[0] for a in self.state if a.pred == "inside" and a.args[1] == d]
            if pull:
                self.state |= {Atom("draweropen", (d,))} | {Atom("notblocked", (m,)) for m in inside}
            else:
                self.state -= {Atom("draweropen", (d,))} | {Atom("notblocked", (m,)) for m in inside}
        elif kind == "arm_pose":
            self.hand_target = args["point"]
            below = (args["point"][0], args["point"][1], 0.0)
            self.view = Viewpoint("hand_top", self.nearest(below, xy=True))
        elif kind == "gripper" and abs(args["open"]) > 0.5 and self.handle is not None:
            self.handle = None
        elif kind == "gripper" and abs(args["open"]) > 0.5:  # radians: -1.57 is fully open
            m = self.held()
            if m is not None and self.hand_target is not None:
                s = self.nearest(self.hand_target, kinds=("immovable",), xy=True)
                self.state -= {Atom("holding", (ROBOT, m))}
                self.state |= {Atom("handempty", (ROBOT,))}
                if robot_domain().is_subtype(self.types[s], "receptacle") or self.types[s] == "drawer":
                    self.state |= {Atom("inside", (m, s))}
                    self.state -= {Atom("notinsideanycontainer", (m,))}
                else:
                    self.state |= {Atom("on", (m, s))}
        elif kind == "sit":
            self.sitting = True
        elif kind == "stand":
            self.sitting = False

    def grasp(self, sensor: str, u: float, v: float) -> bool:
        frame = self._served.get(sensor)
        if frame is None or self.grasp_fails:
            return False
        h, w = frame.segmentation.shape
        r, c = int(round(v)), int(round(u))
        if not (0 <= r < h and 0 <= c < w):
            return False
        # The grasp takes what lies at the pixel or, like a real grasp search, the nearest graspable
        # thing (a movable, a drawer's front) within a few pixels of it.
        win = frame.segmentation[max(r - GRASP_PX, 0):r + GRASP_PX + 1, max(c - GRASP_PX, 0):c + GRASP_PX + 1]
        rows, cols = np.nonzero(np.isin(win, [i for i, n in enumerate(frame.labels) if n in self.types and (
            self.types[n] == "drawer" or robot_domain().is_subtype(self.types[n], "movable"))]))
        if rows.size == 0:
            return False
        j = int(np.argmin((rows - min(r, GRASP_PX)) ** 2 + (cols - min(c, GRASP_PX)) ** 2))
        label = frame.labels[win[rows[j], cols[j]]]
        if label in self.types and self.types[label] == "drawer":
            self.handle = label
            return True
        if not label or label not in self.types or not robot_domain().is_subtype(self.types[label], "movable"):
            return False
        self.state = {a for a in self.state if not (a.pred in ("on", "inside") and a.args[0] == label)}
        self.state -= {Atom("handempty", (ROBOT,))}
        self.state |= {Atom("holding", (ROBOT, label)), Atom("notinsideanycontainer", (label,))}
        return True

    # -- the servicers -----------------------------------------------------------------------

    def _servicers(self):
        fake = self

        def guard(method):
            def wrapped(self_, request, context):
                name = f"{type(self_).__name__.removeprefix('_')}.{method.__name__}"
                with fake.lock:
                    fake.calls.append(name)
                    fake._check_down(context)
                    return method(self_, request, context)
            wrapped.__name__ = method.__name__
            return wrapped

        class Auth(auth_service_pb2_grpc.AuthServiceServicer):
            @guard
            def GetAuthToken(self, request, context):
                if request.username == fake.username and request.password == fake.password:
                    return _ok(auth_pb2.GetAuthTokenResponse(status=auth_pb2.GetAuthTokenResponse.STATUS_OK,
                                                             token="fake-token"))
                return _ok(auth_pb2.GetAuthTokenResponse(status=auth_pb2.GetAuthTokenResponse.STATUS_INVALID_LOGIN))

        class Directory(directory_service_pb2_grpc.DirectoryServiceServicer):
            @guard
            def ListServiceEntries(self, request, context):
                return _ok(directory_pb2.ListServiceEntriesResponse(service_entries=[
                    directory_pb2.ServiceEntry(name=n, type=t, authority="api.spot.robot") for n, t in SERVICES.items()]))

            @guard
            def GetServiceEntry(self, request, context):
                t = SERVICES.get(request.service_name)
                if t is None:
                    return _ok(directory_pb2.GetServiceEntryResponse(
                        status=directory_pb2.GetServiceEntryResponse.STATUS_NONEXISTENT_SERVICE))
                return _ok(directory_pb2.GetServiceEntryResponse(
                    status=directory_pb2.GetServiceEntryResponse.STATUS_OK,
                    service_entry=directory_pb2.ServiceEntry(name=request.service_name, type=t, authority="api.spot.robot")))

        class RobotId(robot_id_service_pb2_grpc.RobotIdServiceServicer):
            @guard
            def GetRobotId(self, request, context):
                rid = robot_id_pb2.RobotId(serial_number="fake-0001", nickname="fake-spot", species="spot")
                rid.software_release.version.major_version = 5
                rid.software_release.version.minor_version = 2
                return _ok(robot_id_pb2.RobotIdResponse(robot_id=rid))

        class TimeSync(time_sync_service_pb2_grpc.TimeSyncServiceServicer):
            @guard
            def TimeSyncUpdate(self, request, context):
                r = time_sync_pb2.TimeSyncUpdateResponse(clock_identifier="fake-clock")
                r.state.status = time_sync_pb2.TimeSyncState.STATUS_OK
                r.state.best_estimate.round_trip_time.nanos = 1000
                r.state.measurement_time.GetCurrentTime()
                return _ok(r)

        class Lease(lease_service_pb2_grpc.LeaseServiceServicer):
            def _lease(self):
                return lease_pb2.Lease(resource="body", epoch=fake.lease_epoch, sequence=[fake.lease_seq],
                                       client_names=["bklva"])

            @guard
            def AcquireLease(self, request, context):
                if fake.lease_owner not in (None, "bklva"):
                    return _ok(lease_pb2.AcquireLeaseResponse(
                        status=lease_pb2.AcquireLeaseResponse.STATUS_RESOURCE_ALREADY_CLAIMED))
                fake.lease_seq += 1
                fake.lease_owner = "bklva"
                return _ok(lease_pb2.AcquireLeaseResponse(status=lease_pb2.AcquireLeaseResponse.STATUS_OK,
                                                          lease=self._lease()))

            @guard
            def RetainLease(self, request, context):
                ok = fake._lease_ok(request.lease)
                return _ok(lease_pb2.RetainLeaseResponse(lease_use_result=lease_pb2.LeaseUseResult(
                    status=lease_pb2.LeaseUseResult.STATUS_OK if ok else lease_pb2.LeaseUseResult.STATUS_OLDER)))

            @guard
            def ReturnLease(self, request, context):
                if fake._lease_ok(request.lease):
                    fake.lease_owner = None
                    fake.lease_returned = True
                    return _ok(lease_pb2.ReturnLeaseResponse(status=lease_pb2.ReturnLeaseResponse.STATUS_OK))
                return _ok(lease_pb2.ReturnLeaseResponse(status=lease_pb2.ReturnLeaseResponse.STATUS_NOT_ACTIVE_LEASE))

            @guard
            def ListLeases(self, request, context):
                return _ok(lease_pb2.ListLeasesResponse())

        class Estop(estop_service_pb2_grpc.EstopServiceServicer):
            @guard
            def GetEstopSystemStatus(self, request, context):
                status = estop_pb2.EstopSystemStatus(stop_level=fake.stop_level)
                if fake.estop_endpoint:
                    e = status.endpoints.add()
                    e.endpoint.role, e.endpoint.name, e.endpoint.unique_id = "PDB_rooted", "operator", "1"
                    e.stop_level = fake.stop_level
                elif fake.stop_level == estop_pb2.ESTOP_LEVEL_NONE:
                    status.stop_level = estop_pb2.ESTOP_LEVEL_NONE
                return _ok(estop_pb2.GetEstopSystemStatusResponse(status=status))

        class Power(power_service_pb2_grpc.PowerServiceServicer):
            @guard
            def PowerCommand(self, request, context):
                r = power_pb2.PowerCommandResponse(power_command_id=1)
                r.lease_use_result.status = (lease_pb2.LeaseUseResult.STATUS_OK if fake._lease_ok(request.lease)
                                             else lease_pb2.LeaseUseResult.STATUS_OLDER)
                if r.lease_use_result.status != lease_pb2.LeaseUseResult.STATUS_OK:
                    r.status = power_pb2.STATUS_IN_PROGRESS
                elif fake.stop_level != estop_pb2.ESTOP_LEVEL_NONE:
                    r.status = power_pb2.STATUS_ESTOPPED
                else:
                    fake.powered = request.request == power_pb2.PowerCommandRequest.REQUEST_ON_MOTORS
                    r.status = power_pb2.STATUS_SUCCESS
                return _ok(r)

            @guard
            def PowerCommandFeedback(self, request, context):
                return _ok(power_pb2.PowerCommandFeedbackResponse(status=power_pb2.STATUS_SUCCESS))

        class Image(image_service_pb2_grpc.ImageServiceServicer):
            def _source(self, name):
                src = image_pb2.ImageSource(name=name, cols=fake.renderer.width, rows=fake.renderer.height,
                                            image_type=image_pb2.ImageSource.IMAGE_TYPE_DEPTH if SOURCES[name][2]
                                            else image_pb2.ImageSource.IMAGE_TYPE_VISUAL)
                k = fake.renderer.intrinsics
                src.pinhole.intrinsics.focal_length.x, src.pinhole.intrinsics.focal_length.y = k[0, 0], k[1, 1]
                src.pinhole.intrinsics.principal_point.x, src.pinhole.intrinsics.principal_point.y = k[0, 2], k[1, 2]
                if SOURCES[name][2]:
                    src.depth_scale = 1000.0
                return src

            @guard
            def ListImageSources(self, request, context):
                return _ok(image_pb2.ListImageSourcesResponse(image_sources=[self._source(n) for n in SOURCES]))

            @guard
            def GetImage(self, request, context):
                frames = fake.frames()
                out = image_pb2.GetImageResponse()
                for req in request.image_requests:
                    r = out.image_responses.add()
                    name = req.image_source_name
                    if name not in SOURCES:
                        r.status = image_pb2.ImageResponse.STATUS_UNKNOWN_CAMERA
                        continue
                    which, sensor, is_depth = SOURCES[name]
                    frame = frames[which]
                    r.status = image_pb2.ImageResponse.STATUS_OK
                    r.source.CopyFrom(self._source(name))
                    h, w = frame.depth.shape
                    img = r.shot.image
                    img.rows, img.cols, img.format = h, w, image_pb2.Image.FORMAT_RAW
                    if is_depth:
                        mm = np.clip(np.round(frame.depth * 1000.0), 0, 65535).astype("<u2")
                        img.pixel_format, img.data = image_pb2.Image.PIXEL_FORMAT_DEPTH_U16, mm.tobytes()
                    else:
                        img.pixel_format = image_pb2.Image.PIXEL_FORMAT_RGB_U8
                        img.data = np.ascontiguousarray(frame.rgb, dtype=np.uint8).tobytes()
                        fake._served[sensor] = frame
                    r.shot.frame_name_image_sensor = sensor
                    r.shot.transforms_snapshot.CopyFrom(fake.snapshot(sensor, frame.pose))
                    r.shot.acquisition_time.GetCurrentTime()
                return _ok(out)

        class RobotState(robot_state_service_pb2_grpc.RobotStateServiceServicer):
            @guard
            def GetRobotState(self, request, context):
                s = robot_state_pb2.RobotState()
                s.kinematic_state.transforms_snapshot.CopyFrom(fake.snapshot())
                s.manipulator_state.is_gripper_holding_item = fake.held() is not None or fake.handle is not None
                s.power_state.motor_power_state = (robot_state_pb2.PowerState.MOTOR_POWER_STATE_ON if fake.powered
                                                   else robot_state_pb2.PowerState.MOTOR_POWER_STATE_OFF)
                e = s.estop_states.add()
                e.name, e.type = "software", robot_state_pb2.EStopState.TYPE_SOFTWARE
                e.state = (robot_state_pb2.EStopState.STATE_NOT_ESTOPPED if fake.stop_level == estop_pb2.ESTOP_LEVEL_NONE
                           else robot_state_pb2.EStopState.STATE_ESTOPPED)
                return _ok(robot_state_pb2.RobotStateResponse(robot_state=s))

        class RobotCommand(robot_command_service_pb2_grpc.RobotCommandServiceServicer):
            @guard
            def RobotCommand(self, request, context):
                kind, args = fake.command_kind(request.command)
                fake.commands.append(kind)
                fake.sent.append((kind, args))
                fault = fake._fault(kind, context)
                r = robot_command_pb2.RobotCommandResponse()
                r.lease_use_result.status = (lease_pb2.LeaseUseResult.STATUS_OK if fake._lease_ok(request.lease)
                                             else lease_pb2.LeaseUseResult.STATUS_OLDER)
                if r.lease_use_result.status != lease_pb2.LeaseUseResult.STATUS_OK:
                    r.status = robot_command_pb2.RobotCommandResponse.STATUS_UNKNOWN
                    return _ok(r)
                if not fake.powered and kind != "stop":
                    r.status = robot_command_pb2.RobotCommandResponse.STATUS_NOT_POWERED_ON
                    return _ok(r)
                cid = fake._next_id
                fake._next_id += 1
                fake._cmds[cid] = {"kind": kind, "args": args, "polls": 0, "done": False,
                                   "hang": kind in fake.hang or fault == "drop"}
                if kind == "stop":
                    fake._cmds[cid]["done"] = True
                r.status = robot_command_pb2.RobotCommandResponse.STATUS_OK
                r.robot_command_id = cid
                return _ok(r)

            @guard
            def RobotCommandFeedback(self, request, context):
                c = fake._cmds.get(request.robot_command_id)
                r = robot_command_pb2.RobotCommandFeedbackResponse()
                if c is None:
                    return _ok(r)
                c["polls"] += 1
                if not c["done"] and not c["hang"] and c["polls"] > fake.polls:
                    c["done"] = True
                    fake.finish(c["kind"], c["args"])
                _feedback(r.feedback, c["kind"], c["done"])
                return _ok(r)

            @guard
            def ClearBehaviorFault(self, request, context):
                return _ok(robot_command_pb2.ClearBehaviorFaultResponse())

        class Manipulation(manipulation_api_service_pb2_grpc.ManipulationApiServiceServicer):
            @guard
            def ManipulationApi(self, request, context):
                fake.commands.append("grasp")
                p = request.pick_object_in_image
                fake.sent.append(("grasp", {"pixel": (p.pixel_xy.x, p.pixel_xy.y)}))
                fake._fault("grasp", context)
                r = manipulation_api_pb2.ManipulationApiResponse()
                r.lease_use_result.status = (lease_pb2.LeaseUseResult.STATUS_OK if fake._lease_ok(request.lease)
                                             else lease_pb2.LeaseUseResult.STATUS_OLDER)
                cid = fake._next_id
                fake._next_id += 1
                fake._cmds[cid] = {"kind": "grasp", "polls": 0, "done": False, "hang": "grasp" in fake.hang,
                                   "pixel": (p.pixel_xy.x, p.pixel_xy.y), "sensor": p.frame_name_image_sensor}
                r.manipulation_cmd_id = cid
                return _ok(r)

            @guard
            def ManipulationApiFeedback(self, request, context):
                c = fake._cmds[request.manipulation_cmd_id]
                c["polls"] += 1
                r = manipulation_api_pb2.ManipulationApiFeedbackResponse(manipulation_cmd_id=request.manipulation_cmd_id)
                if c["hang"] or c["polls"] <= fake.polls:
                    r.current_state = manipulation_api_pb2.MANIP_STATE_MOVING_TO_GRASP
                else:
                    if "ok" not in c:
                        c["ok"] = fake.grasp(c["sensor"], *c["pixel"])
                    r.current_state = (manipulation_api_pb2.MANIP_STATE_GRASP_SUCCEEDED if c["ok"]
                                       else manipulation_api_pb2.MANIP_STATE_GRASP_FAILED)
                return _ok(r)

        return [
            (auth_service_pb2_grpc.add_AuthServiceServicer_to_server, Auth()),
            (directory_service_pb2_grpc.add_DirectoryServiceServicer_to_server, Directory()),
            (robot_id_service_pb2_grpc.add_RobotIdServiceServicer_to_server, RobotId()),
            (time_sync_service_pb2_grpc.add_TimeSyncServiceServicer_to_server, TimeSync()),
            (lease_service_pb2_grpc.add_LeaseServiceServicer_to_server, Lease()),
            (estop_service_pb2_grpc.add_EstopServiceServicer_to_server, Estop()),
            (power_service_pb2_grpc.add_PowerServiceServicer_to_server, Power()),
            (image_service_pb2_grpc.add_ImageServiceServicer_to_server, Image()),
            (robot_state_service_pb2_grpc.add_RobotStateServiceServicer_to_server, RobotState()),
            (robot_command_service_pb2_grpc.add_RobotCommandServiceServicer_to_server, RobotCommand()),
            (manipulation_api_service_pb2_grpc.add_ManipulationApiServiceServicer_to_server, Manipulation()),
        ]


# kind -> (feedback group, its field, the field's message class, status when done, status before)
_FEEDBACK = {
    "walk": ("mobility_command_feedback", "se2_trajectory_feedback", basic.SE2TrajectoryCommand.Feedback,
             "STATUS_AT_GOAL", "STATUS_GOING_TO_GOAL"),
    "stand": ("mobility_command_feedback", "stand_feedback", basic.StandCommand.Feedback,
              "STATUS_IS_STANDING", "STATUS_IN_PROGRESS"),
    "sit": ("mobility_command_feedback", "sit_feedback", basic.SitCommand.Feedback, "STATUS_IS_SITTING",
            "STATUS_IN_PROGRESS"),
    "stow": ("arm_command_feedback", "named_arm_position_feedback", arm.NamedArmPositionsCommand.Feedback,
             "STATUS_COMPLETE", "STATUS_IN_PROGRESS"),
    "arm_pose": ("arm_command_feedback", "arm_cartesian_feedback", arm.ArmCartesianCommand.Feedback,
                 "STATUS_TRAJECTORY_COMPLETE", "STATUS_IN_PROGRESS"),
    "gaze": ("arm_command_feedback", "arm_gaze_feedback", arm.GazeCommand.Feedback, "STATUS_TRAJECTORY_COMPLETE",
             "STATUS_IN_PROGRESS"),
    "gripper": ("gripper_command_feedback", "claw_gripper_feedback", grip.ClawGripperCommand.Feedback,
                "STATUS_AT_GOAL", "STATUS_IN_PROGRESS"),
}
_FEEDBACK["carry"] = _FEEDBACK["stow"]


def _feedback(fb, kind: str, done: bool) -> None:
    """The feedback states a command of ``kind`` goes through: in progress, then done."""
    processing = basic.RobotCommandFeedbackStatus.STATUS_PROCESSING
    if kind == "stop":
        fb.full_body_feedback.status = processing
        return
    if kind not in _FEEDBACK:
        return
    group, field, cls, ok, before = _FEEDBACK[kind]
    part = getattr(fb.synchronized_feedback, group)
    part.status = processing
    getattr(part, field).status = getattr(cls, ok if done else before)


# -- the fake vision-language model ---------------------------------------------------------------

_QUESTION = re.compile(r"^\s*(\d+)\.\s*(\w+)\((.*)\)\s*$")


class WorldVLM:
    """An OpenAI-compatible server answering each predicate question from the fake world's truth.

    ``referents()`` gives the agent's declared names and positions (the environment's
    ``referents``); each name is read as the world's body it resolves to by position.
    """

    def __init__(self, fake: FakeSpot, referents):
        from bklva.perception.vlm import DISPLAY

        self.fake = fake
        self.referents = referents
        self.preds = {v.lower(): k for k, v in DISPLAY.items()}
        self.prompts: list[str] = []
        vlm = self

        class Handler(http.server.BaseHTTPRequestHandler):
            protocol_version = "HTTP/1.1"

            def _send(self, doc: dict) -> None:
                body = json.dumps(doc).encode()
                self.send_response(200)
                self.send_header("Content-Type", "application/json")
                self.send_header("Content-Length", str(len(body)))
                self.end_headers()
                self.wfile.write(body)

            def do_GET(self) -> None:
                self._send({"object": "list", "data": [{"id": "world", "object": "model"}]})

            def do_POST(self) -> None:
                req = json.loads(self.rfile.read(int(self.headers.get("Content-Length") or 0)) or b"{}")
                text = vlm.answer(req.get("messages") or [])
                self._send({"id": "chatcmpl-world", "object": "chat.completion", "created": 0, "model": "world",
                            "choices": [{"index": 0, "message": {"role": "assistant", "content": text},
                                         "finish_reason": "stop"}],
                            "usage": {"prompt_tokens": 1, "completion_tokens": 1, "total_tokens": 2}})

            def log_message(self, *args) -> None:
                pass

        self._httpd = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self._httpd.daemon_threads = True
        threading.Thread(target=self._httpd.serve_forever, daemon=True).start()
        self.base_url = f"http://127.0.0.1:{self._httpd.server_address[1]}/v1"

    def close(self) -> None:
        self._httpd.shutdown()
        self._httpd.server_close()

    def _world_name(self, name: str, places, held) -> str | None:
        if name == ROBOT:
            return ROBOT
        ref = self.referents().get(name)
        if ref is None:
            return None
        body, _ = resolve(ref, places, self.fake.types, held, robot_domain().is_subtype)
        return body

    def answer(self, messages: list) -> str:
        text = ""
        for m in messages:
            c = m.get("content")
            for p in (c if isinstance(c, list) else [{"type": "text", "text": c or ""}]):
                if p.get("type") == "text":
                    text += p.get("text", "")
        self.prompts.append(text)
        tail = text.split("Actual questions", 1)[-1]
        with self.fake.lock:
            places, held, state = self.fake.places(), self.fake.held(), set(self.fake.state)
        lines = []
        for line in tail.splitlines():
            m = _QUESTION.match(line)
            if m is None:
                continue
            pred = self.preds.get(m.group(2).lower(), m.group(2).lower())
            names = [a.split(":")[0].strip() for a in m.group(3).split(",")]
            world = [self._world_name(n, places, held) for n in names]
            true = None not in world and Atom(pred, tuple(world)) in state
            lines.append(f"{m.group(1)}. Seen in the images. [{'Yes' if true else 'No'}]")
        return "\n".join(lines)
