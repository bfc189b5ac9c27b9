"""Ingest: field recordings (MCAP) and labelled images into the frames dataset.

The first step of every field trip: one row per synchronised colour + depth frame in ``frames``,
what was skipped and why in ``ingest_errors`` (see ``docs/ingest.md``).

- ``recordings``: the entry points for recordings: ``IngestOptions``, ``ingest_recording``,
  ``ingest_safely``, ``ingest_paths``, ``expand_paths``, ``IngestSummary``; walk 2 of a recording
  (read the paired messages again, encode on a thread pool, stream rows into the part);
- ``plan``: walk 1, from headers alone: streams, trip facts, colour/depth pairs, each frame's
  calibration, pose and annotation (``plan_recording``, ``Job``, ``trip_facts``);
- ``encode``: one planned frame's pixels -> one frames row (``encode_frame``);
- ``images``: colour images with VIA / COCO polygon labels (``ingest_images``, ``ImagesSummary``);
- ``problems``: what was skipped and why, as ``ingest_errors`` rows, and the ``--strict`` error.

Import each name from the module that defines it, e.g.
``from peduncle.ingest.recordings import IngestOptions, ingest_paths``.
"""
