"""The environment of the processes this package starts names its Fast DDS profile.

Without it a reliable writer asks for acknowledgements every 3 s, not every 20 ms: a
sample DDS had to drop (a starved process's full shared-memory port) is sent again only
then, and a lockstep instant waits for it longer than the simulator's 0.5 s wait.
"""

from dwmr_stsmc.ros.process.rosenv import DISCOVERY_PROFILE, PROFILE_VARIABLES, isolated_env


def test_the_discovery_profile_is_found_and_given_to_the_nodes():
    assert DISCOVERY_PROFILE.is_file(), DISCOVERY_PROFILE
    assert "<heartbeatPeriod>" in DISCOVERY_PROFILE.read_text()
    env = isolated_env(domain_id=7, base={"PATH": "/usr/bin"})
    assert env["FASTRTPS_DEFAULT_PROFILES_FILE"] == str(DISCOVERY_PROFILE)
    assert env["ROS_DOMAIN_ID"] == "7" and env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"


def test_a_profile_of_the_users_own_is_kept():
    env = isolated_env(domain_id=7, base={PROFILE_VARIABLES[0]: "/etc/mine.xml"})
    assert env[PROFILE_VARIABLES[0]] == "/etc/mine.xml"
