"""Data at rest: the recorder (Arrow IPC stream, written off the loop thread), run
folders (recording, configuration, event log, summary), their reader, the summary
statistics and export to CSV/Parquet.

It may import :mod:`rigctl.control` (the frame schema) and the standard libraries it
stores with; nothing of sessions, viewers or studies.
"""
