"""Raw inputs given as URLs (``--raw-dir s3://bucket/waymo/training``): staged into a local folder per machine.

The dataset adapters read local files (pandas, pyarrow, protobuf, XML), so a raw directory on an
object store is copied once per machine into ``$CGTP_CACHE_DIR/raw/<digest of the URL>/`` and read
from there. The folder depends only on the URL, so the driver (which lists the sources) and every
worker on the same machine share one copy; a worker on another machine makes its own on its first
task. Later runs fetch only files whose size changed. For datasets much larger than a worker's disk,
mount the bucket instead (``mountpoint-s3``, ``gcsfuse``) and pass the mount point as a path.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path
from urllib.parse import urlsplit

from cgtp_data.sample_data import cache_dir
from cgtp_data.store.fs import is_url, mirror_tree, url_protocol


def staged_dir(url: str) -> Path:
    """The local folder a URL's files are copied into: ``<cache>/raw/<sha256(url)[:16]>-<last name>``."""
    digest = hashlib.sha256(url.rstrip("/").encode()).hexdigest()[:16]
    name = url.rstrip("/").rsplit("/", 1)[-1] or "root"
    return cache_dir() / "raw" / f"{digest}-{name}"


def stage_input(location: str | os.PathLike[str] | None) -> Path | None:
    """A local path for an input: itself when local, a staged copy (made or refreshed now) for a URL."""
    if location is None:
        return None
    if isinstance(location, str) and is_url(location):
        if url_protocol(location) == "file" and "::" not in location:
            return Path(urlsplit(location).path)
        return mirror_tree(location, staged_dir(location))
    return Path(location)
