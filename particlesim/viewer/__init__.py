"""The browser viewer: ``particlesim view`` watches and steers a run, or plays back a trajectory.

- :mod:`.server`   the HTTP server (stdlib), the page's routes
- :mod:`.protocol` the control messages and frame queries, checked before they reach the run
- :mod:`.stream`   the binary frame: quantised positions, colour bytes, headings
- :mod:`.live`     the step loop behind the page (commands, snapshots, MPI)
- :mod:`.playback` a trajectory played back
- :mod:`.grid_dump` the ``d`` key: the grid's cell occupancy
- :mod:`.browser`  headless Chromium over the DevTools protocol (tests, benchmarks)
- ``static/``      the page: WebGL point sprites, orbit camera, controls (no CDN)

See docs/viewer.md.
"""
