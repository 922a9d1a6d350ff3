"""fingergait.services: the processes and their zenoh transport.

``cli`` (the ``fingergait`` command), ``options`` (shared command-line options),
``transport`` (the only zenoh user: config, key expressions, inboxes), ``plant_service`` /
``controller_service`` (the two processes), ``late_policy`` (realtime late commands),
``figures`` (transport counters), ``monitor``, ``query``, ``demo`` + ``supervisor``
(two child processes on loopback), ``outputs`` (the run folder), ``signals``; what users
look at: ``plots``, ``video`` (offscreen MuJoCo replay), ``report``, ``compare``,
``progress``.
"""
