"""What travels between processes: the fleet's messages and their codecs.

``messages`` (frozen dataclasses, checked where they are built), ``schema`` (field codecs compiled from
the messages' annotations), ``codec`` (msgpack on the wire), ``packet`` (the bit-packed cooperative
acoustic packet) and ``bitpack`` (its DCCL-like schema engine). Importing ``messages`` or ``packet`` loads
no msgpack; only ``codec`` does.
"""
