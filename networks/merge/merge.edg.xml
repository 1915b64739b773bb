<?xml version="1.0" encoding="UTF-8"?>
<edges xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" xsi:noNamespaceSchemaLocation="http://sumo.dlr.de/xsd/edges_file.xsd">
    <edge id="hv_in" from="hv_start" to="merge" numLanes="1" speed="30.00" priority="1"/>
    <edge id="av_in" from="av_start" to="merge" numLanes="1" speed="30.00" priority="1"/>
    <edge id="out" from="merge" to="end" numLanes="1" speed="30.00" priority="1"/>
</edges>
