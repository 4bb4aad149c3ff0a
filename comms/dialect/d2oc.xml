<?xml version="1.0"?>
<!-- The d2oc-swarm MAVLink dialect: common.xml plus the gas-sensor footprint payload message.
     Regenerate the Python module with `python -m comms.dialect.regenerate` after editing. -->
<mavlink>
  <include>common.xml</include>
  <version>3</version>
  <dialect>0</dialect>
  <messages>
    <message id="44100" name="GAS_FOOTPRINT">
      <description>One frame (or one chunk of a frame) of footprint readings from the gas-sensor payload. Each reading is an offset from the vehicle's position at time_usec (east, north, metres) and a measured density per square metre. A frame with more readings than fit in one message is split over frame_count messages sharing frame_seq, with frame_index 0..frame_count-1.</description>
      <field type="uint8_t" name="target_system">System ID of the reader (0 = broadcast).</field>
      <field type="uint64_t" name="time_usec" units="us">Sensor time (vehicle time since boot, sim time in simulation).</field>
      <field type="uint32_t" name="frame_seq">Frame counter, increments by one per frame.</field>
      <field type="uint16_t" name="frame_points">Number of readings in the whole frame.</field>
      <field type="uint8_t" name="frame_index">Index of this chunk in the frame, 0-based.</field>
      <field type="uint8_t" name="frame_count">Number of chunks the frame is split into.</field>
      <field type="uint8_t" name="count">Number of valid entries in this chunk (the rest of the arrays is zero).</field>
      <field type="float" name="radius_m" units="m">Footprint (sensing) radius.</field>
      <field type="float[18]" name="offset_east_m" units="m">East offsets of the readings from the vehicle.</field>
      <field type="float[18]" name="offset_north_m" units="m">North offsets of the readings from the vehicle.</field>
      <field type="float[18]" name="value">Measured density per square metre (ground-truth density plus sensor noise).</field>
    </message>
  </messages>
</mavlink>
