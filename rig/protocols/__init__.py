"""Wire protocols as pure codecs (bytes in, values out; no I/O): HerkuleX, the Arduino bridge."""
