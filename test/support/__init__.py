"""Test support: what the tests share, imported as ``support.<module>``.

``test/conftest.py`` holds the shared fixtures (``ros_run``, ``isolated_process``, the killed
recording); the helpers live here, one home each:

- :mod:`.nodes`: nodes as processes in a domain of the test's own (``RosRun``, through
  :mod:`dwmr_stsmc.ros.process.procs`, the package's one process helper), an environment of its own
  for a process started alone, the recorder, waiting for a log line while the probe spins,
  a trajectory's start pose for the simulator.
- :mod:`.robots`: the one fake robot (``FakeRobot``: standing still, or on a reference,
  scripted by a fault), the reference Path it follows, and a controller started on it
  (``start_tracking``).
- :mod:`.watch`: what the controller publishes as the probe receives it (``Watch``), and
  the figures made of it.
- :mod:`.scenarios`: the one kill scenario (the recorder under load, a signal).
- :mod:`.bags`: bags written like the recorder (closed, or left as a kill leaves them) and
  read by independent readers.
- :mod:`.defaults`: the package's defaults under the tests' short names (imported).
- :mod:`.paths`: the repository, its test path, the ``dwmr`` command.
- :mod:`.nav2`: the stand-in nav2_msgs of ``scripts/build-test-interfaces``, a planner's plan.
- :mod:`.experiments`: core experiments from the fields a test varies.

Pytest's default (``prepend``) import mode puts ``test/`` on ``sys.path`` (the tests and
``conftest.py`` are not in a package: ``test/COLCON_IGNORE`` keeps colcon out of it), so
``support`` imports as a top-level package.
"""
