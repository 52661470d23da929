import pytest

# the shared acceptance checks report the compared values like assertions written in the tests
pytest.register_assert_rewrite("tests.e2e._acceptance")
