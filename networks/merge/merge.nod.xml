<?xml version="1.0" encoding="UTF-8"?>
<!-- Merge: human main road (west) and AV on-ramp joining at 20 degrees. -->
<nodes xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" xsi:noNamespaceSchemaLocation="http://sumo.dlr.de/xsd/nodes_file.xsd">
    <node id="hv_start" x="-300.00" y="0.00" type="dead_end"/>
    <!-- (-300 cos 20°, -300 sin 20°) -->
    <node id="av_start" x="-281.907786" y="-102.606043" type="dead_end"/>
    <node id="merge" x="0.00" y="0.00" type="unregulated" radius="4"/>
    <node id="end" x="250.00" y="0.00" type="dead_end"/>
</nodes>
