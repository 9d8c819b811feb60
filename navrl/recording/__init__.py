"""Evaluation episodes as MCAP files that Foxglove plays, and read back for pictures.

A recording is one MCAP file (zstd-compressed chunks) of JSON messages, each channel with a
``jsonschema`` schema; the Foxglove ones use Foxglove's well-known schema names, so its 3D,
plot and raw-message panels understand them without configuration:

=============  =========================  ==================================================
topic          schema                     what it holds
=============  =========================  ==================================================
/scene         foxglove.SceneUpdate       the map of an episode at its start: walls, obstacles
                                          (cubes, cylinders), goal disk, start, a label, the
                                          robot body (locked to base_link); it deletes the
                                          previous episode's entities
/path          foxglove.SceneUpdate       the trajectory so far, as line strips of up to
                                          PATH_CHUNK_STEPS steps (entities path/0, path/1 …)
/tf            foxglove.FrameTransform    world → base_link: the robot's pose
/pose          foxglove.PoseInFrame       the same pose in the world frame
/scan          foxglove.LaserScan         the lidar as the policy saw it (m, base_link frame)
/navrl/step    navrl.Step                 per step: episode, seed, action, command, reward,
                                          Q-values or actor output; the outcome on the last
=============  =========================  ==================================================

Time is simulated time: one step is ``robot.control_period_s``; episodes follow one another
in episode order, :data:`EPISODE_GAP_S` apart, from time 0; log and publish times are that
time in ns. A metadata record ``navrl`` names the run, checkpoint, world and settings.

The file is written beside its path under a temporary name and appears, renamed, only when
the recording is committed (:mod:`navrl.outputs`). The package takes plain data (a config, arrays, a NavSim's
state); it knows nothing of learners or the store.

Modules: ``schemas`` (topics, frames, JSON schemas), ``trace`` (EpisodeTrace, TraceCollector),
``writer`` (McapRecording), ``reader`` (read_recording).
"""

from navrl.recording.reader import Recording, read_recording
from navrl.recording.schemas import EPISODE_GAP_S, LASER_SCAN_SCHEMA, SCENE_UPDATE_SCHEMA, step_schema
from navrl.recording.trace import EpisodeTrace, TraceCollector
from navrl.recording.writer import McapRecording

__all__ = [
    "EPISODE_GAP_S",
    "LASER_SCAN_SCHEMA",
    "SCENE_UPDATE_SCHEMA",
    "EpisodeTrace",
    "McapRecording",
    "Recording",
    "TraceCollector",
    "read_recording",
    "step_schema",
]
