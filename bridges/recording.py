"""The bridges' plug-ins of the recorder: the instrument in 3D, and the ROS 2 profile.

The console's recorder (:mod:`flexbridge.console.record`) writes JSON and nothing else it
would have to import; these give it the rest:

* :class:`ModelChannels` (a :class:`~flexbridge.console.record.Derive`): each
  instrument's 3D model (``3d/transforms``, ``3d/scene``, ``3d/robot_description``,
  :mod:`.model3d`) beside the JSON messages, at ``rate_hz`` at most;
* :class:`RosForm` (a :class:`~flexbridge.console.record.Form`): the ``ros2`` profile,
  the state as CDR ROS 2 messages on their ROS topic names (:mod:`.ros2types`), which
  ``ros2 bag`` and rosbags read.

:func:`recorder` is the recorder ``flexbridge record`` makes for a profile.
"""

from __future__ import annotations

import json
import threading
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any

from flexbridge.bridges.model3d import DEFAULT_RATE_HZ, SCHEMAS, Model3d
from flexbridge.bridges.ros2types import RosTopic, msgdef, ros_forms, ros_topics, typestore
from flexbridge.common.keys import Keys
from flexbridge.common.messages import Message
from flexbridge.console.record import Entry, Recorder, RecordError, schema_bytes

PROFILES = ("json", "ros2")
"""``json``: every topic, JSON with JSON schemas (profile-less MCAP, Foxglove opens it);
``ros2``: the state as CDR ROS 2 messages (ros2-profile MCAP, ros2 bag and rosbags read it)."""


class ModelChannels:
    """Each instrument's 3D model, derived from its messages (thread-safe)."""

    def __init__(self, rate_hz: float = DEFAULT_RATE_HZ) -> None:
        """Transforms at ``rate_hz`` at most (of the slave's clock).

        Raises:
            RecordError: ``rate_hz`` is not above 0 and at most 1000.
        """
        if not 0 < rate_hz <= 1000:
            raise RecordError(f"--3d-rate {rate_hz:g}: must be above 0 and at most 1000")
        self.rate_hz = rate_hz
        self.models: dict[tuple[str, str], Model3d] = {}
        self.on_new_model: Callable[[str, str, Model3d], object] | None = None
        """Called with (prefix, instrument, model) for each instrument's new model (the
        recorder's command asks the slave for its geometry there)."""
        self._lock = threading.Lock()

    def derive(self, prefix: str, instrument: str, msg: Message) -> list[Entry]:
        """The 3D model's messages that ``msg`` makes due."""
        with self._lock:
            model = self.models.get((prefix, instrument))
            new = model is None
            if model is None:
                model = self.models[(prefix, instrument)] = Model3d(
                    instrument, rate_hz=self.rate_hz
                )
        if new and self.on_new_model is not None:
            self.on_new_model(prefix, instrument, model)
        out = []
        for topic, data, epoch in model.see(msg):
            name, schema = SCHEMAS[topic]
            out.append(
                Entry(
                    f"{prefix}/{instrument}/{topic}",
                    topic,
                    json.dumps(data).encode(),
                    name,
                    schema_bytes(name, schema),
                    epoch,
                )
            )
        return out


class RosForm:
    """The ``ros2`` profile: the state as CDR on the ROS 2 topic names."""

    profile = "ros2"
    message_encoding = "cdr"
    schema_encoding = "ros2msg"

    def __init__(self) -> None:
        """The form; rosbags must be installed (the ``bridges`` extra).

        Raises:
            ModuleNotFoundError: rosbags is missing.
        """
        typestore()  # before the file exists: the extra it needs is there
        self._topics: dict[tuple[str, str], dict[str, RosTopic]] = {}
        """Each instrument's topic names, worked out on its first message."""

    def entries(self, prefix: str, instrument: str, topic: str, msg: Any) -> list[Entry]:
        """The message's ROS forms; none for what has no ROS form (commands, diagnostics)."""
        forms = ros_forms(msg, topic, instrument) if isinstance(msg, Message) else []
        if not forms:
            return []
        topics = self._topics.get((prefix, instrument))
        if topics is None:  # once per instrument, not per message
            topics = self._topics[(prefix, instrument)] = ros_topics(Keys(instrument, prefix))
        return [
            Entry(
                topics[suffix].topic,
                topic,
                cdr,
                ros_type,
                msgdef(ros_type).encode(),
                msg.stamp_epoch,
                getattr(msg, "seq", None) or 0,
            )
            for suffix, ros_type, cdr in forms
        ]


def recorder(
    path: str | Path,
    *,
    stream: IO[bytes] | None = None,
    profile: str = "json",
    model_rate_hz: float | None = DEFAULT_RATE_HZ,
) -> Recorder:
    """A recorder of ``profile`` (one of :data:`PROFILES`).

    ``model_rate_hz``: the json profile also writes the instrument's 3D model at this rate
    at most; None: not.

    Raises:
        RecordError: an unknown profile, a rate out of range, the file exists or cannot
            be created.
    """
    if profile not in PROFILES:
        raise RecordError(f"--profile {profile}: must be one of {', '.join(PROFILES)}")
    if profile == "ros2":
        return Recorder(path, stream=stream, form=RosForm())
    derive = [] if model_rate_hz is None else [ModelChannels(model_rate_hz)]
    return Recorder(path, stream=stream, derive=derive)
