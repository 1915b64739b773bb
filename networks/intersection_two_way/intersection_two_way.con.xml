<?xml version="1.0" encoding="UTF-8"?>
<connections xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" xsi:noNamespaceSchemaLocation="http://sumo.dlr.de/xsd/connections_file.xsd">
    <connection from="av_in" to="av_out" fromLane="0" toLane="0"/>
    <connection from="sn_in" to="sn_out" fromLane="0" toLane="0"/>
    <connection from="ns_in" to="ns_out" fromLane="0" toLane="0"/>
</connections>
