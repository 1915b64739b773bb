<?xml version="1.0" encoding="UTF-8"?>
<!-- Single signalised stop line on a straight road; state is set over TraCI. -->
<nodes xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" xsi:noNamespaceSchemaLocation="http://sumo.dlr.de/xsd/nodes_file.xsd">
    <node id="start" x="-300.00" y="0.00" type="dead_end"/>
    <node id="light" x="0.00" y="0.00" type="traffic_light" tl="light" radius="4"/>
    <node id="end" x="250.00" y="0.00" type="dead_end"/>
</nodes>
