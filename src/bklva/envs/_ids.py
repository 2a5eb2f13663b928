"""The Gymnasium ids of the robot tasks (kept apart so registering imports nothing heavy)."""

# Gymnasium id -> bklva task name.
TASK_IDS = {
    "bklva/CupPickPlace-v0": "cup-pick-place",
    "bklva/DrawerCleaning-v0": "drawer-cleaning",
    "bklva/EmptyCupRemoval-v0": "empty-cup-removal",
    "bklva/SortWeight-v0": "sort-weight",
}
MAX_EPISODE_STEPS = 200  # the CLI's default step limit
