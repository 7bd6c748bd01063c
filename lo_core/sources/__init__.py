"""Readers of sequences on disk, one kind of file per module: ROS bags (``rosbag``), folders of scans
(``scan_folder``, rings recovered by ``scan_layout``), lo-bench folders (``lobench_folder``), and the
scan cache (``scan_cache``). What a user names as SOURCE is resolved to one of them, or to a catalogue
name, by :mod:`lo_core.source_resolver`; these modules import neither it nor the catalogue.
"""
