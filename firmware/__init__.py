"""exomuscle firmware package."""
