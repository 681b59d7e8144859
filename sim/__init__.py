"""Virtual CAN plant: the quadricycle, its road, inverter and sensors behind the bus."""
