"""`matatee`, the project's command line (no ROS needed): one module per subcommand, dispatched
from main.py."""
