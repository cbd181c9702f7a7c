"""Host clock to GPS time from PPS edges and receiver time messages; per-sample
GPS times for accelerometer FIFO batches; merging the streams in GPS time.
Values in, values out: no I/O here.
"""
