"""exomuscle hil package."""
