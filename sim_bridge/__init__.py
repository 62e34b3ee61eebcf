"""The simulated world at the far end of the link: Delilah plant, stepper servo, sensors."""
