"""The core the laws stand on: vectors, the jit helper, rates, the ticks' modes.

It imports nothing of the project: master's and slave's laws and ticks import only this and
each other, the runtime (`channel`) and the composer (`quadteleop`) build on them.
"""
