"""The four nodes and their pure logic, side by side: ``controller`` with ``control_loop``,
``control_status``, ``loop_timing`` and ``ordered_reader``; ``simulator`` with
``sim_loop``; ``reference`` with ``follow_logic``; ``recorder``. The pure modules import no
ROS and are tested without it."""
