"""The sans-I/O coordination core of one robot.

It imports no zenoh, asyncio, time, random, threading or socket (tests/test_core_purity.py
walks the import graph). Time and randomness are arguments; messages in, messages out.
"""
