"""Bags -> dataset: find and read bags (salvaging damaged MCAP), align topics into control steps, label
transitions, write the HDF5 dataset, report. Imports without rclpy."""
