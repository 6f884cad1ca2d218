"""The flight log: MCAP with JSON messages, JSON-schema'd so Foxglove plots every field.

* :mod:`companion.log.schema`: the channels (topics, their schemas, the latched ones);
* :mod:`companion.log.writer`: the writer (fsync each second, rotation, the size cap,
  disk full) and the log's file name;
* :mod:`companion.log.process` and :mod:`companion.log.child`: the service runs that
  writer in a process of its own, fed through a pipe (the control process only encodes
  each record once), which finishes the file even when the service is killed;
* :mod:`companion.log.reader`: reading a file, torn or whole, or a rotated flight's files.

The records themselves are :mod:`companion.records`; ``companion report`` turns a log into
scored traces (:func:`companion.report.traces_from_log`).
"""
