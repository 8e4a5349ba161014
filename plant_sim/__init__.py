"""plant_sim: the differential-drive robot of the paper and its wheel drives, as a CAN node."""
