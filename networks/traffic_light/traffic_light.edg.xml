<?xml version="1.0" encoding="UTF-8"?>
<edges xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" xsi:noNamespaceSchemaLocation="http://sumo.dlr.de/xsd/edges_file.xsd">
    <edge id="approach" from="start" to="light" numLanes="1" speed="30.00" priority="1"/>
    <edge id="exit" from="light" to="end" numLanes="1" speed="30.00" priority="1"/>
</edges>
