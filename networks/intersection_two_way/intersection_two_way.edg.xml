<?xml version="1.0" encoding="UTF-8"?>
<edges xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" xsi:noNamespaceSchemaLocation="http://sumo.dlr.de/xsd/edges_file.xsd">
    <edge id="av_in" from="west" to="center" numLanes="1" speed="30.00" priority="1"/>
    <edge id="av_out" from="center" to="east" numLanes="1" speed="30.00" priority="1"/>
    <edge id="sn_in" from="south" to="center" numLanes="1" speed="30.00" priority="1"/>
    <edge id="sn_out" from="center" to="north" numLanes="1" speed="30.00" priority="1"/>
    <edge id="ns_in" from="north" to="center" numLanes="1" speed="30.00" priority="1"/>
    <edge id="ns_out" from="center" to="south" numLanes="1" speed="30.00" priority="1"/>
</edges>
