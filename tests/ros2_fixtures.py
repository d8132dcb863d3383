"""ROS 2 recordings for the importer's end-to-end tests, written with the official
`mcap_ros2.writer.Writer` and the message definitions as `ros2 bag record` stores them
(`ros2msg`: the type's own `.msg` text, then each dependency after a line of `=` and
`MSG: pkg/Type`), plus the alignment rule computed independently in plain numpy.

Nothing here imports the project: what the tests expect comes from the messages written
here, not from the importer.
"""

from __future__ import annotations

import io
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from mcap_ros2.writer import Writer
from PIL import Image

# ---------------------------------------------------------------------------------------------
# message definitions (ROS 2 Humble's .msg files, comments trimmed but kept as comments)

SEP = "=" * 80

TIME_MSG = """\
# This message communicates ROS Time defined here:
# https://design.ros2.org/articles/clock_and_time.html

# The seconds component, valid over all int32 values.
int32 sec

# The nanoseconds component, valid in the range [0, 10e9).
uint32 nanosec
"""

HEADER_MSG = """\
# Standard metadata for higher-level stamped data types.
# This is generally used to communicate timestamped data
# in a particular coordinate frame.

# Two-integer timestamp that is expressed as seconds and nanoseconds.
builtin_interfaces/Time stamp

# Transform frame with which this data is associated.
string frame_id
"""

JOINT_STATE_MSG = """\
# This is a message that holds data to describe the state of a set of torque controlled joints.
#
# The state of each joint (revolute or prismatic) is defined by:
#  * the position of the joint (rad or m),
#  * the velocity of the joint (rad/s or m/s) and
#  * the effort that is applied in the joint (Nm or N).
#
# Each joint is uniquely identified by its name
# The header specifies the time at which the joint states were recorded. All the joint states
# in one message have to be recorded at the same time.
#
# All arrays in this message should have the same size, or be empty.
# This is the only way to uniquely associate the joint name with the correct
# states.

std_msgs/Header header

string[] name
float64[] position
float64[] velocity
float64[] effort
"""

IMAGE_MSG = """\
# This message contains an uncompressed image
# (0, 0) is at top-left corner of image

std_msgs/Header header # Header timestamp should be acquisition time of image
                             # Header frame_id should be optical frame of camera
                             # origin of frame should be optical center of cameara
                             # +x should point to the right in the image
                             # +y should point down in the image
                             # +z should point into to plane of the image

uint32 height                # image height, that is, number of rows
uint32 width                 # image width, that is, number of columns

# The legal values for encoding are in file src/image_encodings.cpp
# If you want to standardize a new string format, join
# ros-users@lists.ros.org and send an email proposing a new encoding.

string encoding       # Encoding of pixels -- channel meaning, ordering, size
                      # taken from the list of strings in include/sensor_msgs/image_encodings.hpp

uint8 is_bigendian    # is this data bigendian?
uint32 step           # Full row length in bytes
uint8[] data          # actual matrix data, size is (step * rows)
"""

COMPRESSED_IMAGE_MSG = """\
# This message contains a compressed image.

std_msgs/Header header # Header timestamp should be acquisition time of image
                             # Header frame_id should be optical frame of camera
                             # origin of frame should be optical center of cameara
                             # +x should point to the right in the image
                             # +y should point down in the image
                             # +z should point into to plane of the image

string format                # Specifies the format of the data
                             #   Acceptable values:
                             #     jpeg, png, tiff

uint8[] data                 # Compressed image buffer
"""

TWIST_MSG = """\
# This expresses velocity in free space broken into its linear and angular parts.

Vector3  linear
Vector3  angular
"""

VECTOR3_MSG = """\
# This represents a vector in free space.

# This is semantically different than a point.
# A vector is always anchored at the origin.
# When a transform is applied to a vector, it is translated by the origin.
# This is semantically different than a point.

float64 x
float64 y
float64 z
"""

BOOL_MSG = "bool data\n"
STRING_MSG = "string data\n"


def msgdef(main: str, *deps: tuple[str, str]) -> str:
    """The `ros2msg` text rosbag2 stores: the type's definition, then each dependency."""
    return main + "".join(f"\n{SEP}\nMSG: {name}\n{text}" for name, text in deps)


HEADER_DEPS = (("std_msgs/Header", HEADER_MSG), ("builtin_interfaces/Time", TIME_MSG))

SCHEMAS = {
    "sensor_msgs/msg/JointState": msgdef(JOINT_STATE_MSG, *HEADER_DEPS),
    "sensor_msgs/msg/Image": msgdef(IMAGE_MSG, *HEADER_DEPS),
    "sensor_msgs/msg/CompressedImage": msgdef(COMPRESSED_IMAGE_MSG, *HEADER_DEPS),
    "geometry_msgs/msg/Twist": msgdef(TWIST_MSG, ("geometry_msgs/Vector3", VECTOR3_MSG)),
    "std_msgs/msg/Bool": BOOL_MSG,
    "std_msgs/msg/String": STRING_MSG,
}

# ---------------------------------------------------------------------------------------------
# the scene: what every topic carried, kept to compute the expected dataset from

JOINTS = ["shoulder", "elbow", "wrist"]
MAPPED_JOINTS = ["wrist", "shoulder", "elbow"]  # the state's order in the mappings
WIDTH, HEIGHT = 64, 48
T_BASE = 1_735_000_000_000_000_000  # ns, a plausible wall clock

STATE_TOPIC = "/joint_states"
ACTION_TOPIC = "/cmd_vel"
FRONT_TOPIC = "/camera/front/image_raw"
WRIST_TOPIC = "/camera/wrist/image_raw/compressed"
ACTOR_TOPIC = "/teleop/active"
OTHER_TOPIC = "/rosout_like"


@dataclass
class Stream:
    """One topic's messages: log times (ns) and, per message, the values a mapping reads."""

    topic: str
    schema: str
    times: np.ndarray  # int64 ns, increasing: the MCAP log_time
    values: np.ndarray | None = None  # (n, width) float64: what the mapping selects
    frames: list[np.ndarray] = field(default_factory=list)  # (H, W, 3) uint8 as decoded
    jpeg: list[bytes] = field(default_factory=list)
    stamps: np.ndarray | None = None  # int64 ns: header.stamp, for types with a header


@dataclass
class Scene:
    streams: dict[str, Stream]

    def __getitem__(self, topic: str) -> Stream:
        return self.streams[topic]


def jittered(rng: np.random.Generator, hz: float, start_s: float, end_s: float, jitter_s: float) -> np.ndarray:
    """Nominal ticks of a `hz` publisher in [start_s, end_s), each moved by up to ±jitter_s."""
    n = int(np.floor((end_s - start_s) * hz))
    nominal = start_s + np.arange(n) / hz
    t = nominal + rng.uniform(-jitter_s, jitter_s, n)
    ns = T_BASE + np.round(t * 1e9).astype(np.int64)
    assert np.all(np.diff(ns) > 0)
    return ns


def image(rng: np.random.Generator) -> np.ndarray:
    """A 64x48 frame with structure (gradient + a random block) and noise, unique per call."""
    y, x = np.mgrid[0:HEIGHT, 0:WIDTH]
    img = np.stack([x * 4, y * 5, np.full_like(x, 90)], axis=-1).astype(np.int32)
    cy, cx = int(rng.integers(0, HEIGHT - 10)), int(rng.integers(0, WIDTH - 10))
    img[cy : cy + 10, cx : cx + 10] = rng.integers(0, 256, 3)
    img += rng.integers(-6, 7, img.shape)
    return np.clip(img, 0, 255).astype(np.uint8)


def jpeg(img: np.ndarray) -> tuple[bytes, np.ndarray]:
    """JPEG bytes made with PIL, and the pixels they decode to (with PIL, as LeRobot does)."""
    buf = io.BytesIO()
    Image.fromarray(img).save(buf, format="JPEG", quality=90)
    data = buf.getvalue()
    return data, np.asarray(Image.open(io.BytesIO(data)).convert("RGB"))


def make_scene(
    rng: np.random.Generator,
    duration_s: float = 3.0,
    camera_gap_s: tuple[float, float] | None = None,
    jitter_s: float = 0.002,
) -> Scene:
    """JointState 100 Hz, Image rgb8 30 Hz, CompressedImage JPEG 15 Hz, Twist 50 Hz, the Bool
    `/teleop/active` at 20 Hz toggling every ~0.7 s, and an unrelated String topic at 2 Hz.
    Streams start at staggered times so the control clock starts at the latest first sample.
    `camera_gap_s = (a, b)`: the front camera sends nothing in [a, b)."""
    streams = {}

    t = jittered(rng, 100, 0.013, duration_s, jitter_s)
    streams[STATE_TOPIC] = Stream(STATE_TOPIC, "sensor_msgs/msg/JointState", t, rng.uniform(-3, 3, (len(t), 3)))

    t = jittered(rng, 50, 0.004, duration_s, jitter_s)
    streams[ACTION_TOPIC] = Stream(ACTION_TOPIC, "geometry_msgs/msg/Twist", t, rng.uniform(-1, 1, (len(t), 4)))

    t = jittered(rng, 30, 0.052, duration_s, jitter_s)
    if camera_gap_s is not None:
        a, b = (T_BASE + int(x * 1e9) for x in camera_gap_s)
        t = t[(t < a) | (t >= b)]
    streams[FRONT_TOPIC] = Stream(FRONT_TOPIC, "sensor_msgs/msg/Image", t, frames=[image(rng) for _ in t])

    t = jittered(rng, 15, 0.031, duration_s, jitter_s)
    wrist = Stream(WRIST_TOPIC, "sensor_msgs/msg/CompressedImage", t)
    for _ in t:
        data, pixels = jpeg(image(rng))
        wrist.jpeg.append(data)
        wrist.frames.append(pixels)
    streams[WRIST_TOPIC] = wrist

    t = jittered(rng, 20, 0.021, duration_s, jitter_s)
    active = (((t - T_BASE) / 1e9 + 0.35) // 0.7).astype(np.int64) % 2 == 1
    streams[ACTOR_TOPIC] = Stream(ACTOR_TOPIC, "std_msgs/msg/Bool", t, active.astype(np.float64)[:, None])

    t = jittered(rng, 2, 0.1, duration_s, 0.0)
    streams[OTHER_TOPIC] = Stream(OTHER_TOPIC, "std_msgs/msg/String", t)

    # Acquisition stamps a little before the recorder logged each message.
    for s in streams.values():
        if s.schema in HEADER_TYPES:
            s.stamps = s.times - rng.integers(500_000, 3_000_000, len(s.times))
            assert np.all(np.diff(s.stamps) > 0)
    return Scene(streams)


# ---------------------------------------------------------------------------------------------
# writing


HEADER_TYPES = ("sensor_msgs/msg/JointState", "sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage")


def header(s: Stream, i: int, frame_id: str) -> dict:
    stamp = int(s.stamps[i])
    return {"stamp": {"sec": stamp // 1_000_000_000, "nanosec": stamp % 1_000_000_000}, "frame_id": frame_id}


def write_scene(
    path: Path,
    scene: Scene,
    rng: np.random.Generator,
    *,
    skip: tuple[str, ...] = (),
    retype: dict[str, str] | None = None,
    edit=None,
) -> Path:
    """Writes the scene as a ROS 2 MCAP (zstd chunks, as rosbag2's mcap plugin does), messages
    in log-time order across topics. `skip`: topics left out. `retype`: topic -> another
    topic's schema, written on this topic instead (a topic whose type does not match).
    `edit(topic, i, msg)`: returns message i of the topic as written (a bad message)."""
    retype = retype or {}
    messages = []
    for topic, s in scene.streams.items():
        if topic in skip:
            continue
        source = scene[retype[topic]] if topic in retype else s
        for i, t in enumerate(s.times):
            messages.append((int(t), topic, source.schema, i, source))
    messages.sort(key=lambda m: (m[0], m[1]))
    with open(path, "wb") as f, Writer(f) as w:
        schemas = {}
        for t, topic, schema_name, i, source in messages:
            if schema_name not in schemas:
                schemas[schema_name] = w.register_msgdef(schema_name, SCHEMAS[schema_name])
            i = min(i, len(source.times) - 1)
            msg = message(schema_name, source, i, t, rng)
            if edit is not None:
                msg = edit(topic, i, msg)
            w.write_message(topic, schemas[schema_name], msg, log_time=t, publish_time=t - 100_000)
    return path


def message(schema: str, s: Stream, i: int, t: int, rng: np.random.Generator) -> dict:
    if schema == "sensor_msgs/msg/JointState":
        order = rng.permutation(len(JOINTS))  # each message lists the joints in its own order
        pos = s.values[i]
        return {
            "header": header(s, i, "base_link"),
            "name": [JOINTS[j] for j in order],
            "position": [float(pos[j]) for j in order],
            "velocity": [float(pos[j] * 0.5) for j in order],
            "effort": [float(-pos[j]) for j in order],
        }
    if schema == "geometry_msgs/msg/Twist":
        vx, vy, vz, wz = (float(v) for v in s.values[i])
        return {"linear": {"x": vx, "y": vy, "z": vz}, "angular": {"x": 0.25, "y": -0.5, "z": wz}}
    if schema == "sensor_msgs/msg/Image":
        img = s.frames[i]
        return {
            "header": header(s, i, "front_optical"),
            "height": HEIGHT,
            "width": WIDTH,
            "encoding": "rgb8",
            "is_bigendian": 0,
            "step": WIDTH * 3,
            "data": img.tobytes(),
        }
    if schema == "sensor_msgs/msg/CompressedImage":
        return {"header": header(s, i, "wrist_optical"), "format": "jpeg", "data": s.jpeg[i]}
    if schema == "std_msgs/msg/Bool":
        return {"data": bool(s.values[i, 0])}
    if schema == "std_msgs/msg/String":
        return {"data": f"[INFO] node alive {i}"}
    raise ValueError(schema)


def read_back(path: Path) -> dict[str, list[tuple[int, str, object]]]:
    """Every message decoded by mcap_ros2's own reader: topic -> [(log_time, schema, msg)]."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    out: dict[str, list] = {}
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for schema, channel, msg, decoded in reader.iter_decoded_messages():
            out.setdefault(channel.topic, []).append((msg.log_time, schema.name, decoded))
    return out


# ---------------------------------------------------------------------------------------------
# mappings

ROLE_TOPICS = {
    "state[0]": STATE_TOPIC,
    "action[0]": ACTION_TOPIC,
    "camera.front": FRONT_TOPIC,
    "camera.wrist": WRIST_TOPIC,
    "actor": ACTOR_TOPIC,
}


def mapping_toml(
    *,
    fps: int = 10,
    rule: str = "previous",
    max_staleness_s: float = 0.1,
    names: list[str] | None = None,
    state_field: str = "position",
    state_schema: str | None = None,
    cameras: tuple[str, ...] = ("front", "wrist"),
    camera_staleness: dict[str, float] | None = None,
    header_stamps: bool = False,
    task: str = "pick the cube",
) -> str:
    """A mapping of the scene's topics: state = the joints' positions picked by name (by
    default in another order than any message lists them), action = Twist's linear x, y, z
    and angular z, the cameras, the actor from `/teleop/active`. `header_stamps`: the state
    and the cameras are placed at their `header.stamp` (Twist and Bool have no header)."""
    stamp_line = 'stamp = "header"\n' if header_stamps else ""
    names = MAPPED_JOINTS if names is None else names
    schema_line = f'schema = "{state_schema}"\n' if state_schema else ""
    cams = {"front": FRONT_TOPIC, "wrist": WRIST_TOPIC}
    camera_tables = ""
    for c in cameras:
        camera_tables += f'\n[[camera]]\nname = "{c}"\ntopic = "{cams[c]}"\n{stamp_line}'
        if c in (camera_staleness or {}):
            camera_tables += f"max_staleness_s = {camera_staleness[c]}\n"
    return f"""\
name = "test-arm"
fps = {fps}
robot_type = "test_arm"
task = "{task}"

[alignment]
rule = "{rule}"
max_staleness_s = {max_staleness_s}

[[state]]
topic = "{STATE_TOPIC}"
{schema_line}{stamp_line}field = "{state_field}"
names = {json.dumps(names)}

[[action]]
topic = "{ACTION_TOPIC}"
fields = ["linear.x", "linear.y", "linear.z", "angular.z"]
{camera_tables}
[actor]
topic = "{ACTOR_TOPIC}"
field = "data"
"""


# ---------------------------------------------------------------------------------------------
# the alignment rule, independently


@dataclass
class Expected:
    """What the import must produce for one file imported as one episode."""

    ticks: np.ndarray  # every control tick (ns)
    kept: np.ndarray  # bool per tick
    picks: dict[str, np.ndarray]  # role -> sample index per tick
    staleness_s: dict[str, np.ndarray]  # role -> staleness per tick (s)
    stale: dict[str, np.ndarray]  # role -> bool per tick: over its limit

    @property
    def steps(self) -> int:
        return int(self.kept.sum())

    @property
    def dropped(self) -> int:
        return len(self.ticks) - self.steps

    def kept_pick(self, role: str) -> np.ndarray:
        return self.picks[role][self.kept]


def sample_times(s: Stream, header_stamps: bool) -> np.ndarray:
    return s.stamps if header_stamps and s.stamps is not None else s.times


def pick(times: np.ndarray, ticks: np.ndarray, rule: str) -> np.ndarray:
    """Per tick, the index of the sample the rule takes: `previous` the latest at or before
    the tick, `nearest` the closest (a tie goes to the earlier). Plain loops, on purpose."""
    out = np.empty(len(ticks), dtype=np.int64)
    for k, t in enumerate(ticks):
        before = [j for j in range(len(times)) if times[j] <= t]
        after = [j for j in range(len(times)) if times[j] > t]
        p = before[-1] if before else None
        if rule == "previous":
            assert p is not None
            out[k] = p
            continue
        n = after[0] if after else None
        if p is None:
            out[k] = n
        elif n is None:
            out[k] = p
        else:
            out[k] = n if (times[n] - t) < (t - times[p]) else p
    return out


def expected_alignment(
    scene: Scene,
    roles: dict[str, str],
    fps: int,
    rule: str,
    limit_s: float,
    limits: dict[str, float] | None = None,
    header_stamps: bool = False,
) -> Expected:
    """The control clock from the latest first sample of the aligned streams, every 1/fps,
    ending at min over streams of (last sample + its limit), capped at the latest last sample;
    each stream's pick by the rule; a tick is kept when no pick is staler than its stream's
    limit (`limits[role]`, else `limit_s`). `header_stamps`: streams with a header are timed
    by it, the others by log_time."""
    times = {r: sample_times(scene[t], header_stamps) for r, t in roles.items()}
    lim = {r: (limits or {}).get(r, limit_s) for r in roles}
    t0 = max(int(ts[0]) for ts in times.values())
    last_any = max(int(ts[-1]) for ts in times.values())
    end = min(min(int(ts[-1]) + int(lim[r] * 1e9) for r, ts in times.items()), last_any)
    ticks = []
    k = 0
    while (t := t0 + round(k * 1e9 / fps)) <= end:
        ticks.append(t)
        k += 1
    ticks = np.asarray(ticks, dtype=np.int64)
    picks, staleness, stale = {}, {}, {}
    kept = np.ones(len(ticks), dtype=bool)
    for r, ts in times.items():
        idx = pick(ts, ticks, rule)
        s = np.abs(ticks - ts[idx]) / 1e9
        picks[r], staleness[r], stale[r] = idx, s, s > lim[r]
        kept &= ~stale[r]
    return Expected(ticks, kept, picks, staleness, stale)


def percentile(values: np.ndarray, q: float) -> float:
    """Nearest rank (numpy's `inverted_cdf`)."""
    return float(np.percentile(values, q * 100, method="inverted_cdf"))
