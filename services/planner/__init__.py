"""The planner: a shared-autonomy local planner that follows the user and keeps the ride smooth."""
