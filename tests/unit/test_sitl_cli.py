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


def test_a_bad_option_is_one_line_naming_it(capsys):
    """Not argparse's usage block of ten lines before the error."""
    for argv in (["--bogus"], ["--gcs", "foo"], ["--followers", "x"]):
        with pytest.raises(SystemExit) as exc:
            main(argv)
        err = capsys.readouterr().err
        assert exc.value.code == 2 and err.count("\n") == 1 and err.startswith("mavform-sitl: error: "), err


def test_help_shows_defaults_as_typed_and_no_none(capsys):
    with pytest.raises(SystemExit):
        main(["--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "(default: None)" not in text and "(default: False)" not in text and "('127.0.0.1'" not in text
    assert "(default: 127.0.0.1:14550)" in text and "(default: 127.0.0.1:14540)" in text


CTRL_C_IN_NUMPY = """
import sys

class CtrlC:                                   # Ctrl-C while numpy is being imported
    def find_spec(self, name, path=None, target=None):
        if name == "numpy":
            raise KeyboardInterrupt
        return None

sys.meta_path.insert(0, CtrlC())
from {module} import main
sys.exit(main(["--help"]))
"""


@pytest.mark.parametrize("module, status", [("sitl.cli", 0), ("mavform.cli", 130)])
def test_ctrl_c_while_the_command_starts_is_one_line_not_a_traceback(module, status):
    import subprocess
    import sys

    res = subprocess.run([sys.executable, "-c", CTRL_C_IN_NUMPY.replace("{module}", module)], capture_output=True,
                         text=True, timeout=60)
    assert res.returncode == status and "Traceback" not in res.stderr, (res.returncode, res.stderr)
    assert res.stderr.endswith("interrupted\n") and res.stderr.count("\n") == 1, res.stderr
