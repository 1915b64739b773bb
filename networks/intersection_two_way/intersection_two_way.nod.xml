<?xml version="1.0" encoding="UTF-8"?>
<!-- Unsignalised crossing: AV west->east on a one-way road, HVs both ways on a two-way
     road (south->north and north->south). -->
<nodes xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" xsi:noNamespaceSchemaLocation="http://sumo.dlr.de/xsd/nodes_file.xsd">
    <node id="west" x="-300.00" y="0.00" type="dead_end"/>
    <node id="east" x="250.00" y="0.00" type="dead_end"/>
    <node id="south" x="0.00" y="-300.00" type="dead_end"/>
    <node id="north" x="0.00" y="300.00" type="dead_end"/>
    <node id="center" x="0.00" y="0.00" type="unregulated" radius="4"/>
</nodes>
