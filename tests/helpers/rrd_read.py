"""Reading an .rrd back with rerun's own reader (shared by the live-view and replay tests)."""
from pathlib import Path


def rrd_rows(path: Path) -> dict[str, int]:
    """Rows per entity path (non-static) of an .rrd."""
    import rerun.chunk as rr_chunk

    rows: dict[str, int] = {}
    for c in rr_chunk.RrdReader(str(path)).stream().to_chunks():
        if not c.is_static:
            rows[c.entity_path] = rows.get(c.entity_path, 0) + c.num_rows
    return rows
