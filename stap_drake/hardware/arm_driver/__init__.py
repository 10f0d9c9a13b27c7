"""``stap-drake arm-driver``: a second process that plays the robot on an LCM bus."""
