"""``mavform-sitl``'s command line: bad input is one line on stderr and exit code 2, never a traceback."""

import pytest

from sitl.cli import main

EPHEMERAL = ["--gcs-base-port", "0", "--sup-base-port", "0", "--gcs", "127.0.0.1:9", "--duration", "0.1"]


@pytest.mark.parametrize("followers", ["255", "300"])
def test_more_followers_than_mavlink_sysids_is_one_line(followers, capsys):
    """Follower i is sysid i + 1: 255 followers would need sysid 256 (it was a ValueError traceback from the
    codec)."""
    assert main(["--followers", followers, *EPHEMERAL]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "at most 254" in err and "Traceback" not in err, err
