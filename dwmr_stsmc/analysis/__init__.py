"""Results from runs: ``evaluate`` (figures of merit from bags), ``plotting``, ``replay``
(a bag through a controller, offline or through the node), ``study`` (Monte Carlo studies),
``tune`` (Optuna), ``batch_pool`` and ``dask_local`` (chunks on a process pool or a Dask
cluster), ``ros_run`` (one experiment through ROS, recorded and evaluated)."""
