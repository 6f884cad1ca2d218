"""The flight log: MCAP with JSON messages, JSON-schema'd so Foxglove plots every field.

* :mod:`companion.log.schema`: the channels (topics, their schemas, the latched ones);
* :mod:`companion.log.writer`: the writer thread (fsync each second, rotation, the size
  cap, disk full) and the log's file name;
* :mod:`companion.log.reader`: reading a file, torn or whole, or a rotated flight's files.

The records themselves are :mod:`companion.records`; ``companion report`` turns a log into
scored traces (:func:`companion.report.traces_from_log`).
"""
