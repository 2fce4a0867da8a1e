"""Topic <-> (sensor, role) maps of the two TIERS releases, from data_manifest.json."""

from __future__ import annotations

from dataclasses import dataclass

from lidarbench.pipeline.errors import NoSuchStreamError
from lidarbench.pipeline.manifest import Manifest, Release, Topic, load_manifest

PSEUDO_SENSORS = ("MOCAP", "GNSS")


@dataclass(frozen=True)
class TopicMap:
    release: Release
    entries: tuple[Topic, ...]
    manifest: Manifest
    overrides: tuple[tuple[str, str, str], ...] = ()  # (sensor name, role, topic) replacing the release's

    @classmethod
    def from_manifest(
        cls,
        release: Release,
        manifest: Manifest | None = None,
        overrides: dict[tuple[str, str], str] | None = None,
    ) -> TopicMap:
        manifest = manifest or load_manifest()
        if release not in manifest.topics:
            raise KeyError(f"unknown release {release!r}; known: {', '.join(manifest.topics)}")
        tmap = cls(release, tuple(manifest.topics_for(release)), manifest)
        if overrides:
            named = tuple((tmap.sensor_name(s), r, t) for (s, r), t in overrides.items())
            tmap = cls(release, tmap.entries, manifest, named)
        return tmap

    def sensor_name(self, sensor: str) -> str:
        """Table I name of a sensor given by name or key ('OS0' -> 'OS0-128'); MOCAP/GNSS pass through."""
        if sensor.upper() in PSEUDO_SENSORS:
            return sensor.upper()
        return self.manifest.sensor(sensor).name

    def topic(self, sensor: str, role: str) -> str:
        name = self.sensor_name(sensor)
        for s, r, topic in self.overrides:
            if s == name and r == role:
                return topic
        for t in self.entries:
            if t.sensor == name and t.role == role:
                return t.topic
        roles = sorted({t.role for t in self.entries if t.sensor == name})
        raise NoSuchStreamError(
            f"release {self.release!r} has no {role!r} topic for {name}; its roles: {', '.join(roles) or 'none'}"
        )

    def entry(self, topic: str) -> Topic | None:
        for t in self.entries:
            if t.topic == topic:
                return t
        return None

    @property
    def topic_names(self) -> set[str]:
        return {t.topic for t in self.entries}
