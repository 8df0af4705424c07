"""exomuscle host package."""
