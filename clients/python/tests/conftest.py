"""pytest's set-up: the package under test is installed in the environment (README,
"Install"); the stand-in robot (fake_franka.py) is found beside the tests."""
