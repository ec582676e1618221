"""One entry for every recording source ``session import`` takes.

``example:NAME`` (a shipped example), ``dataset:NAME`` (a registry dataset, fetched and
cached: :mod:`palpate.runs.datasets`), a ROS 1 ``.bag`` or a ROS 2 bag folder
(:mod:`palpate.runs.bags`), a pickled pose list (``.p``, ``.pkl``, ``.pickle``:
:mod:`palpate.runs.pose_pickle`), or a dVRK sweep CSV.
"""

from __future__ import annotations

from pathlib import Path

from palpate.runs.recordings import SweepRecording, import_recording, recording_from_arrays

__all__ = ["import_any"]


def import_any(source: str, *, detrend: bool = True, pose_topic: str | None = None, probe_topic: str | None = None) -> tuple[SweepRecording, Path]:
    """The cleaned recording of ``source`` and the local path it was read from."""
    from palpate.runs import bags, datasets, pose_pickle
    from palpate.runs.examples import resolve_input

    if source.startswith(datasets.PREFIX):
        name = source[len(datasets.PREFIX):]
        path = datasets.fetch_dataset(name)
        return datasets.load_file(path, datasets.DATASETS[name].format, detrend=detrend), path
    if pose_pickle.is_pose_pickle(source):
        path = Path(source)
        return datasets.load_file(path, "pose-pickle", detrend=detrend), path
    if bags.is_bag(source):
        path = Path(source)
        values, positions, sha = bags.read_bag(path, pose_topic=pose_topic or bags.DEFAULT_POSE_TOPIC,
                                               probe_topic=probe_topic or bags.DEFAULT_PROBE_TOPIC)
        name = path.stem if path.suffix == ".bag" else path.name
        return recording_from_arrays(name, values, positions, sha=sha, source=str(path), detrend=detrend), path
    path = resolve_input(source)
    return import_recording(path, detrend=detrend), path
