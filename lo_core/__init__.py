"""lo_core: the LiDAR odometry building blocks, data model and metrics of lo-bench."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("lo-bench")
except PackageNotFoundError:  # running from a source tree that was never installed
    __version__ = "0+unknown"
